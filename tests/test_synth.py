"""Synthetic world generator: determinism, nuPlan GeoPackage contract, numpy-1-loadable pickles,
frame format, ingest, route/ego consistency and variety."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import pickle
import pickletools
from pathlib import Path

import numpy as np
import pyogrio
import pytest
import shapely
from PIL import Image

from clear_data.errors import ConfigError
from clear_data.geometry import box_corners, ego_corners, yaw_from_quaternion
from clear_data.synth.actors import spawn_fleet
from clear_data.synth.gpkg_writer import LAYERS
from clear_data.synth.lanenet import build_lanenet
from clear_data.synth.log_writer import CAMERAS, dumps
from clear_data.synth.maps import build_map
from clear_data.synth.params import LOCATIONS, SynthParams
from clear_data.synth.render import scaled_intrinsic
from clear_data.synth.timing import ego_arrivals, ego_signal_plan
from clear_data.synth.traffic import free_flow
from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from pipelines.synth import SynthConfig, run

LOGS, FRAMES, SEED = 4, 16, 11  # one log per location
IMAGE_SIZE = (320, 180)

FRAME_KEYS = {
    "token", "frame_idx", "timestamp", "log_name", "log_token", "scene_name", "scene_token", "map_location",
    "vehicle_name", "roadblock_ids", "traffic_lights", "ego2global_translation", "ego2global_rotation",
    "ego_dynamic_state", "driving_command", "can_bus", "lidar_path", "lidar2ego_translation", "lidar2ego_rotation",
    "cams", "sample_prev", "sample_next", "anns",
}
CAMERA_KEYS = {"data_path", "sensor2lidar_rotation", "sensor2lidar_translation", "cam_intrinsic", "distortion"}
ANN_KEYS = {"gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens"}
# nuplan-maps.md §3-4: every layer NAVSIM/nuPlan read, with the columns they index
SPEC_COLUMNS = {
    "lanes_polygons": {"lane_fid", "lane_group_fid", "lane_index", "left_boundary_fid", "right_boundary_fid", "speed_limit_mps"},
    "lane_connectors": {"exit_lane_fid", "entry_lane_fid", "lane_group_connector_fid", "speed_limit_mps",
                        "traffic_light_stop_line_fids", "intersection_fid"},
    "gen_lane_connectors_scaled_width_polygons": {"lane_connector_fid", "left_boundary_fid", "right_boundary_fid"},
    "baseline_paths": {"lane_fid", "lane_connector_fid"},
    "boundaries": set(), "lane_groups_polygons": set(),
    "lane_group_connectors": {"from_lane_group_fid", "to_lane_group_fid", "intersection_fid"},
    "intersections": set(), "stop_polygons": {"stop_polygon_type_fid"}, "crosswalks": set(), "walkways": set(),
    "carpark_areas": set(), "generic_drivable_areas": set(), "road_segments": set(), "meta": {"key", "value"},
}
SET_A = Path(__file__).resolve().parents[2] / "shared" / "conformance" / "set_a"  # optional reference
ALLOWED_GLOBALS = {("numpy", "array"), ("numpy", "zeros"), ("builtins", "float"), ("builtins", "int"), ("builtins", "bool")}


@pytest.fixture(scope="module")
def synth_world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth_world")
    summary = run(SynthConfig(out=out, logs=LOGS, seed=SEED, frames=FRAMES, image_size=IMAGE_SIZE))
    assert len(summary.logs) == LOGS and summary.scenes > 0
    return out


@pytest.fixture(scope="module")
def default_world(tmp_path_factory) -> Path:
    """``clear-data synth`` with its defaults (8 logs of 40 frames, seed 0): the embedded demo / test data."""
    out = tmp_path_factory.mktemp("default_world")
    run(SynthConfig(out=out, images=False))
    return out


def _logs(world: Path) -> list[Path]:
    return sorted((world / "navsim_logs" / "synthetic").glob("*.pkl"))


def _frames(world: Path) -> list[list[dict]]:
    return [pickle.loads(p.read_bytes()) for p in _logs(world)]


def _gpkg(world: Path, location) -> Path:
    return world / "maps" / location.name / location.version / "map.gpkg"


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_and_prefix_worlds(synth_world, tmp_path):
    run(SynthConfig(out=tmp_path, logs=LOGS, seed=SEED, frames=FRAMES, workers=2, image_size=IMAGE_SIZE))
    assert _tree(tmp_path) == _tree(synth_world)
    run(SynthConfig(out=tmp_path, logs=1, seed=SEED, frames=FRAMES, images=False, image_size=IMAGE_SIZE))  # rerun
    assert not list((tmp_path / "sensor_blobs").rglob("*.jpg"))  # images of the previous run removed
    assert [p.name for p in _logs(tmp_path)] == [_logs(synth_world)[0].name]  # stale logs removed
    assert _logs(tmp_path)[0].read_bytes() == _logs(synth_world)[0].read_bytes()  # log i depends on (seed, i) only


def test_images_where_the_cams_point_at_the_size_the_intrinsic_describes(synth_world):
    root = synth_world / "sensor_blobs" / "synthetic"
    for frames in _frames(synth_world):
        for frame in frames:
            for name, cam in frame["cams"].items():
                path = root / cam["data_path"]
                assert path.is_file() == (name in ("CAM_F0", "CAM_L0", "CAM_R0")), path
                np.testing.assert_array_equal(cam["cam_intrinsic"], scaled_intrinsic(IMAGE_SIZE))
            with Image.open(root / frame["cams"]["CAM_F0"]["data_path"]) as image:
                assert image.size == IMAGE_SIZE and image.format == "JPEG"


def test_image_flags_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="--cameras"):
        SynthConfig(out=tmp_path, cameras=("CAM_X9",))
    with pytest.raises(ConfigError, match="--image-size"):
        SynthConfig(out=tmp_path, image_size=(8, 8))


def test_other_seed_other_world():
    a, b = (build_map(LOCATIONS[0], 0, np.random.default_rng([s, 0, 0]), SynthParams()) for s in (SEED, SEED + 1))
    assert [r.ref.length for r in a.roadblocks] != [r.ref.length for r in b.roadblocks]


def test_geopackage_layers_columns_crs_and_meta(synth_world):
    reference = SET_A / "maps" / "us-nv-las-vegas-strip" / "9.15.1915" / "map.gpkg"
    ref_layers = ({name: pyogrio.read_info(reference, layer=name) for name, _ in pyogrio.list_layers(reference)}
                  if reference.is_file() else None)
    for loc in LOCATIONS:
        path = _gpkg(synth_world, loc)
        layers = [name for name, _ in pyogrio.list_layers(path)]
        assert layers == list(LAYERS) and set(layers) == set(SPEC_COLUMNS)
        for name in layers:
            info = pyogrio.read_info(path, layer=name)
            fields = dict(zip(info["fields"], info["dtypes"]))
            assert SPEC_COLUMNS[name] <= set(fields), name
            assert info["geometry_type"] == LAYERS[name][0] and info["fid_column"] == "fid"
            if ref_layers is not None:  # the conformance map: same layers, columns, types
                ref = ref_layers[name]
                assert fields == dict(zip(ref["fields"], ref["dtypes"])), name
                assert info["geometry_type"] == ref["geometry_type"]
            if name != "meta":
                assert info["crs"] == f"EPSG:{loc.epsg}" and info["features"] > 0, name
        _, meta = pyogrio.read_arrow(path, layer="meta")
        pairs = dict(zip(meta["key"].to_pylist(), meta["value"].to_pylist()))
        assert pairs == {"projectedCoordSystem": f"EPSG:{loc.epsg}", "version": loc.version, "location": loc.name}


def test_fids_unique_and_connectivity(synth_world):
    every = []
    for loc in LOCATIONS:
        path = _gpkg(synth_world, loc)
        tables = {name: pyogrio.read_arrow(path, layer=name, return_fids=True)[1] for name in LAYERS if name != "meta"}
        for t in tables.values():
            every += t["fid"].to_pylist()
        lanes, conns = tables["lanes_polygons"], tables["lane_connectors"]
        lane_ids = set(lanes["fid"].to_pylist())
        assert lanes["lane_fid"].to_pylist() == lanes["fid"].to_pylist()
        assert set(conns["exit_lane_fid"].to_pylist()) <= lane_ids and set(conns["entry_lane_fid"].to_pylist()) <= lane_ids
        base = tables["baseline_paths"]
        assert set(base["lane_fid"].drop_null().to_pylist()) == lane_ids
        assert set(base["lane_connector_fid"].drop_null().to_pylist()) == set(conns["fid"].to_pylist())
        assert base["lane_fid"].null_count == conns.num_rows  # NULL, not 0, where a row is a connector's
        gen = tables["gen_lane_connectors_scaled_width_polygons"]
        assert sorted(gen["lane_connector_fid"].to_pylist()) == sorted(conns["fid"].to_pylist())
        groups = set(tables["lane_groups_polygons"]["fid"].to_pylist())
        bconn = tables["lane_group_connectors"]
        assert set(bconn["from_lane_group_fid"].to_pylist()) <= groups and set(bconn["to_lane_group_fid"].to_pylist()) <= groups
        assert set(conns["lane_group_connector_fid"].to_pylist()) == set(bconn["fid"].to_pylist())
        stops = set(tables["stop_polygons"]["fid"].to_pylist())
        assert all(s and set(map(int, s.split(","))) <= stops for s in conns["traffic_light_stop_line_fids"].to_pylist())
        isect = set(tables["intersections"]["fid"].to_pylist())
        assert set(conns["intersection_fid"].to_pylist()) <= isect
    assert len(every) == len(set(every))


def test_pickles_name_only_numpy_1_and_builtins_globals(synth_world):
    seen = set()

    class Recorder(pickle.Unpickler):
        def find_class(self, module, name):
            seen.add((module, name))
            return super().find_class(module, name)

    for path in _logs(synth_world):
        data = path.read_bytes()
        Recorder(io.BytesIO(data)).load()
        strings = [arg for op, arg, _ in pickletools.genops(data) if isinstance(arg, str)]
        assert not [s for s in strings if s.startswith("numpy.") or s == "numpy._core"]
    assert seen and seen <= ALLOWED_GLOBALS


def test_compat_pickler_round_trips_arrays_and_scalars():
    value = {"a": np.arange(6, dtype=np.float64).reshape(2, 3) / 7, "e": np.zeros((0, 7)), "s": np.array(["ab", "c"]),
             "i": np.array([1, 0, 0, 0], dtype=np.int64), "b": np.array([True, False]), "x": np.float32(1.5), "n": np.int64(3)}
    back = pickle.loads(dumps(value))
    for key in ("a", "e", "s", "i", "b"):
        assert back[key].dtype == value[key].dtype and back[key].shape == value[key].shape
        assert back[key].tobytes() == value[key].tobytes()
    assert type(back["x"]) is float and back["x"] == 1.5 and type(back["n"]) is int


def test_frames_have_every_key_type_and_convention(synth_world):
    conformance = sorted((SET_A / "navsim_logs" / "synthetic").glob("*.pkl"))
    reference = pickle.loads(conformance[0].read_bytes())[1] if conformance else _frames(synth_world)[0][1]
    assert set(reference) == FRAME_KEYS
    for frames in _frames(synth_world):
        ts = np.array([f["timestamp"] for f in frames])
        assert (np.diff(ts) == 500_000).all() and 1.5e15 < ts[0] < 1.7e15
        for i, f in enumerate(frames):
            assert set(f) == FRAME_KEYS and f["frame_idx"] == i
            assert len(f["token"]) == 16 and int(f["token"], 16) >= 0
            assert all(type(f[k]) is type(reference[k]) for k in FRAME_KEYS - {"sample_prev", "sample_next"})
            assert f["sample_prev"] == (frames[i - 1]["token"] if i else None)
            assert f["sample_next"] == (frames[i + 1]["token"] if i + 1 < len(frames) else None)
            assert f["map_location"] in {loc.name for loc in LOCATIONS}
            assert f["ego2global_translation"].shape == (3,) and f["ego2global_rotation"].shape == (4,)
            assert abs(np.linalg.norm(f["ego2global_rotation"]) - 1) < 1e-12
            assert len(f["ego_dynamic_state"]) == 4 and all(type(v) is float for v in f["ego_dynamic_state"])
            cmd = f["driving_command"]
            assert cmd.shape == (4,) and cmd.dtype == np.int64 and cmd.sum() == 1
            assert set(f["cams"]) == set(CAMERAS) and all(set(c) == CAMERA_KEYS for c in f["cams"].values())
            assert all(isinstance(r, str) for r in f["roadblock_ids"]) and f["roadblock_ids"]
            assert all(type(c) is int and type(r) is bool for c, r in f["traffic_lights"])
            anns = f["anns"]
            n = len(anns["gt_boxes"])
            assert set(anns) == ANN_KEYS and anns["gt_boxes"].shape == (n, 7) and anns["gt_velocity_3d"].shape == (n, 3)
            assert len(anns["gt_names"]) == len(anns["instance_tokens"]) == len(anns["track_tokens"]) == n
            assert (np.hypot(anns["gt_boxes"][:, 0], anns["gt_boxes"][:, 1]) <= 80.0).all()


def _layer_geoms(path: Path, layer: str) -> dict[str, shapely.Geometry]:
    _, t = pyogrio.read_arrow(path, layer=layer, return_fids=True)
    return dict(zip(map(str, t["fid"].to_pylist()), shapely.from_wkb(t["geom"].to_pylist())))


def test_ego_motion_route_and_utm_coordinates(synth_world):
    for frames in _frames(synth_world):
        loc = next(loc for loc in LOCATIONS if loc.name == frames[0]["map_location"])
        path = _gpkg(synth_world, loc)
        polys = {**_layer_geoms(path, "lane_groups_polygons"), **_layer_geoms(path, "lane_group_connectors")}
        xy = np.array([f["ego2global_translation"][:2] for f in frames])
        assert np.allclose(xy.mean(axis=0), loc.origin, atol=2000.0)  # UTM-sized, near the location's origin
        speed = np.array([f["ego_dynamic_state"][0] for f in frames])
        moved = np.hypot(*np.diff(xy, axis=0).T) / 0.5
        assert np.abs(moved - (speed[1:] + speed[:-1]) / 2).max() < 0.5  # velocity consistent with the poses
        for f in frames:  # the route starts with the block under the rear axle
            first = polys[f["roadblock_ids"][0]]
            assert first.distance(shapely.Point(*f["ego2global_translation"][:2])) < 0.5
            assert all(r in polys for r in f["roadblock_ids"])


@pytest.mark.parametrize("world_name", ["synth_world", "default_world"])
def test_expert_stays_on_the_pdm_drivable_area_and_hits_nothing(world_name, request):
    """The logged ego footprint: corners inside roadblock / intersection / carpark polygons (PDM DAC), no box touched."""
    world = request.getfixturevalue(world_name)
    areas = {}
    ego = shapely.Polygon(ego_corners(np.zeros(3)))
    for frames in _frames(world):
        loc = next(loc for loc in LOCATIONS if loc.name == frames[0]["map_location"])
        if loc.name not in areas:
            path = _gpkg(world, loc)
            areas[loc.name] = shapely.union_all([g for layer in ("lane_groups_polygons", "intersections", "carpark_areas")
                                                 for g in _layer_geoms(path, layer).values()])
        pose = np.array([[*f["ego2global_translation"][:2], yaw_from_quaternion(f["ego2global_rotation"])] for f in frames])
        corners = ego_corners(pose)  # (F, 4, 2)
        assert shapely.contains_xy(areas[loc.name], corners[..., 0], corners[..., 1]).all()
        b = np.concatenate([f["anns"]["gt_boxes"] for f in frames])  # (K, 7) every frame's boxes, ego frame
        assert not shapely.intersects(ego, shapely.polygons(box_corners(b[:, [0, 1, 6]], b[:, 3] / 2.0, b[:, 4] / 2.0))).any()


def test_world_variety(synth_world):
    frames = _frames(synth_world)
    names = {n for log in frames for f in log for n in f["anns"]["gt_names"].tolist()}
    assert {"vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "generic_object"} <= names
    changes = sum(dict(a["traffic_lights"]).get(c) != r for log in frames for a, b in zip(log, log[1:])
                  for c, r in b["traffic_lights"])
    assert changes > 0
    assert any(f["driving_command"][1] == 0 for log in frames for f in log)  # some turns
    assert {f["map_location"] for log in frames for f in log} == {loc.name for loc in LOCATIONS}
    moving = [max(f["ego_dynamic_state"][0] for f in log) > 3.0 for log in frames]
    assert sum(moving) >= 2
    for loc in LOCATIONS:
        path = _gpkg(synth_world, loc)
        assert pyogrio.read_info(path, layer="carpark_areas")["features"] >= 1
        _, base = pyogrio.read_arrow(path, layer="baseline_paths")
        lines = shapely.from_wkb(base["geom"].to_pylist())
        turn = [abs(np.diff(np.unwrap(np.arctan2(*np.diff(shapely.get_coordinates(g), axis=0).T[::-1])))).sum() for g in lines]
        assert max(turn) > np.pi / 3  # curved lanes (bends, turns)
        _, lanes = pyogrio.read_arrow(path, layer="lanes_polygons")
        assert max(lanes["lane_index"].to_pylist()) >= 1  # multi-lane roads


def test_ingest_of_a_small_world(synth_world, tmp_path):
    from clear_data.tables import Dataset
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest

    summary = ingest(IngestConfig(synth_world / "navsim_logs", synth_world / "maps", tmp_path / "ds", progress=False))
    assert summary.exit_code == 0
    scenes = Dataset(tmp_path / "ds").read("scenes")
    assert scenes.num_rows == LOGS * (FRAMES - 13)
    assert all(len(r) > 0 for r in scenes["roadblock_ids"].to_pylist())


def test_default_world_shows_the_maneuvers_the_toolkit_labels(default_world, tmp_path):
    """CLEAR trains maneuver-diverse generators on this data: the experts' 4 s futures (the ``maneuver`` column
    of ingested scenes) must turn both ways and change lanes, not mostly wait (it was 57 % stop, 1 % turns)."""
    from clear_data.tables import Dataset
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest

    ingest(IngestConfig(default_world / "navsim_logs", default_world / "maps", tmp_path / "ds", progress=False))
    scenes = Dataset(tmp_path / "ds").read("scenes", columns=["log_name", "maneuver", "ego_velocity"])
    names = np.array(scenes["maneuver"].to_pylist())
    share = {name: float(np.mean(names == name)) for name in MANEUVER_NAMES}
    assert len(names) == 8 * (40 - 13)
    assert share["stop"] <= 0.30 and share["creep"] <= 0.05, share
    assert share["left_turn"] >= 0.08 and share["right_turn"] >= 0.08, share
    assert share["lane_change_left"] + share["lane_change_right"] >= 0.04, share
    speed = np.hypot(*np.array(scenes["ego_velocity"].to_pylist())[:, :2].T)
    assert speed.mean() > 5.0  # m/s (it was 4.6, and 0.9 in the stop scenes)
    logs = np.array(scenes["log_name"].to_pylist())
    per_log = np.array([speed[logs == log].mean() for log in np.unique(logs)])
    assert (per_log < 0.5).sum() == 1 and (per_log > 3.0).sum() == 7, per_log  # one log waits at a red light


def test_signals_never_give_crossing_movements_green_together():
    """Per-log signal plans only move a junction's offset: conflicting connectors are never enterable at once."""
    for k, loc in enumerate(LOCATIONS):
        net = build_lanenet(build_map(loc, k, np.random.default_rng([SEED, 0, k]), SynthParams()))
        conn = np.flatnonzero(net.is_conn)
        shifted = dataclasses.replace(net, sig_offset=net.sig_offset + 17.3 * net.intersection)
        pairs = np.argwhere(np.triu(net.conflict))
        assert len(pairs) > 0
        for lanenet in (net, shifted):
            for t in np.arange(0.0, float(net.sig_cycle[conn].max()), 0.25):
                may, _, _ = lanenet.lights(t)
                assert not (may[pairs[:, 0]] & may[pairs[:, 1]]).any(), (loc.name, t)


def test_ego_signal_plan_times_the_ego_into_green():
    """Fitted to the ego's arrivals, each junction on its route is green when it gets there (red only where asked)."""
    params = SynthParams(ego_red_p=0.0)
    loc = LOCATIONS[0]
    net = build_lanenet(build_map(loc, 0, np.random.default_rng([SEED, 0, 0]), params))
    timed = 0
    for index in range(6):
        rng = np.random.default_rng([SEED, 1, index])
        fleet, _, _ = spawn_fleet(net, rng, params, 25.6)
        trace = free_flow(net, fleet.take([0]), -params.warmup_s, 256, params.dt)
        arrivals = ego_arrivals(net, fleet, trace, -params.warmup_s, params.dt)
        plan = ego_signal_plan(net, arrivals, rng, params, 19.5)
        for a in arrivals:
            may, amber, _ = plan.lights(a.t)
            assert may[a.piece] and not amber[a.piece]
            timed += 1
        assert (plan.sig_offset[~np.isin(net.intersection, [a.junction for a in arrivals])]
                == net.sig_offset[~np.isin(net.intersection, [a.junction for a in arrivals])]).all()
    assert timed >= 4
    # a waiting log: the ego starts at a stop line whose light stays red through the log, then turns green
    rng = np.random.default_rng([SEED, 1, 99])
    fleet, _, _ = spawn_fleet(net, rng, params, 25.6, waits=True)
    assert fleet.init_v[0] == 0.0
    trace = free_flow(net, fleet.take([0]), -params.warmup_s, 256, params.dt)
    first = ego_arrivals(net, fleet, trace, -params.warmup_s, params.dt)[0]
    plan = ego_signal_plan(net, [first], rng, params, 19.5, hold=True)
    enterable = np.array([plan.lights(t)[0][first.piece] for t in np.arange(-6.0, 30.0, 0.1)])
    assert not enterable[:256].any() and enterable[256:].any()
