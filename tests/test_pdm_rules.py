"""Each PDMS rule on a hand-built world: a straight two-lane eastbound road with one westbound lane.

    y =  7.0  ┌───────────────── RB2 / L3 (westbound, off route) ─────────────────┐
    y =  3.5  ├───────────────── RB1 / L1 (eastbound, route)   ───────────────────┤
    y =  0.0  ├───────────────── RB1 / L2 (eastbound, route, ego lane) ───────────┤
    y = -3.5  └───────────────────────────────────────────────────────────────────┘  x = 0 … 300

States are written directly (the scorer takes simulated states), 41 steps at 0.1 s.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import shapely
import shapely.affinity

from clear_data.errors import ConfigError, ShapeError
from clear_data.pdm import config
from clear_data.pdm.records import DrivableMap, Observation
from clear_data.pdm.scoring.aggregate import ep_v1
from clear_data.pdm.scoring.batch import ScoringContext, build_batch
from clear_data.pdm.scoring.evaluate import pool_scores, proposal_scores
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.spatial.drivable import index_drivable_map, is_in_layer, points_in_polygons
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.versions import PDMS, metric_version

T_STATES, T_OBS = 41, 51
EGO_LANE_Y = -1.75


def road() -> DrivableMap:
    box = shapely.box
    tokens = ["RB1", "RB2", "L1", "L2", "L3"]
    types = [config.ROADBLOCK, config.ROADBLOCK, config.LANE, config.LANE, config.LANE]
    polygons = [box(0, -3.5, 300, 3.5), box(0, 3.5, 300, 7.0), box(0, 0, 300, 3.5), box(0, -3.5, 300, 0), box(0, 3.5, 300, 7.0)]
    arr = np.empty(len(polygons), dtype=object)
    arr[:] = polygons
    return DrivableMap(np.asarray(tokens, dtype=object), np.asarray(types), arr)


def observation(objects: list[dict]) -> Observation:
    """Objects: token, category, x0, y0, speed (along +x unless ``heading``), length, width, optional heading."""
    A = len(objects)
    t = np.arange(T_OBS) * 0.1
    x, y, h = np.zeros((T_OBS, A)), np.zeros((T_OBS, A)), np.zeros((T_OBS, A))
    for a, o in enumerate(objects):
        heading = o.get("heading", 0.0)
        x[:, a] = o["x0"] + np.cos(heading) * o["speed"] * t
        y[:, a] = o["y0"] + np.sin(heading) * o["speed"] * t
        h[:, a] = heading
    agent = np.array([o["category"] in ("vehicle", "pedestrian", "bicycle") for o in objects], dtype=bool)
    return Observation(
        tokens=np.array([o["token"] for o in objects], dtype=object), present=np.ones((T_OBS, A), bool), x=x, y=y,
        heading=h, length=np.array([o.get("length", 5.0) for o in objects]), width=np.array([o.get("width", 2.0) for o in objects]),
        is_agent=agent, category=np.array([o["category"] for o in objects], dtype=object), unique_heading=h[0].copy(),
        unique_speed=np.where(agent, [o["speed"] for o in objects], 0.0), red_light_tokens=np.zeros(0, dtype=object),
        red_light_polygons=np.zeros(0, dtype=object), red_light_present=np.zeros((T_OBS, 0), bool),
    )


def context(objects=()) -> ScoringContext:
    dmap = road()
    centerline = PDMPath.from_poses(np.column_stack([np.arange(0.0, 301.0), np.full(301, EGO_LANE_Y), np.zeros(301)]))
    return ScoringContext(observation(list(objects)), index_drivable_map(dmap, (100.0, 0.0)), centerline, ("L1", "L2"))


def states(x0=20.0, y0=EGO_LANE_Y, v=10.0, heading=0.0, ax=0.0, yaw_rate=0.0, dy=0.0) -> np.ndarray:
    """One proposal (1, 41, 11): constant speed along ``heading``; ``dy`` m/s of sideways drift."""
    t = np.arange(T_STATES) * 0.1
    s = np.zeros((1, T_STATES, config.STATE_SIZE))
    s[0, :, config.X] = x0 + np.cos(heading) * v * t
    s[0, :, config.Y] = y0 + np.sin(heading) * v * t + dy * t
    s[0, :, config.HEADING] = heading + yaw_rate * t
    s[0, :, config.VX] = v
    s[0, :, config.AX] = ax
    return s


def metrics(objects, *proposals) -> SimpleNamespace:
    """v1.1 sub-scores of the proposals, with each first failure's step (and NC's token)."""
    batch = build_batch(np.concatenate(proposals), context(objects))
    r = proposal_scores(PDMS, batch)
    return SimpleNamespace(**{name: r[name].value for name in r}, collision_token=r["nc"].token,
                           collision_time_idx=r["nc"].step, ttc_time_idx=r["ttc"].step, off_road_time_idx=r["dac"].step,
                           progress_raw=ego_progress(batch))


def pooled(proposals, ctx) -> SimpleNamespace:
    """Scores of proposals scored together, EP over the pool (PDM-Closed's own ranking)."""
    return SimpleNamespace(**pool_scores(PDMS, proposals, ctx))


# --- no at-fault collisions ---------------------------------------------------------------------

def test_rear_ending_a_slower_lead_car_is_at_fault():
    lead = dict(token="lead", category="vehicle", x0=40.0, y0=EGO_LANE_Y, speed=2.0)
    m = metrics([lead], states(x0=20.0, v=15.0))
    assert m.nc[0] == 0.0 and m.collision_token[0] == "lead"
    # front bumper 24.049 + 15 t meets the lead's rear 37.5 + 2 t at t ≈ 1.03 s
    assert m.collision_time_idx[0] == 11
    assert m.ttc[0] == 0.0 and m.ttc_time_idx[0] < m.collision_time_idx[0]


def test_hitting_a_stopped_car_is_at_fault_and_a_clear_road_is_not():
    parked = dict(token="parked", category="vehicle", x0=40.0, y0=EGO_LANE_Y, speed=0.0)
    m = metrics([parked], states(x0=20.0, v=15.0), states(x0=20.0, y0=5.25, v=15.0))
    assert m.nc.tolist() == [0.0, 1.0]


def test_collision_with_a_static_object_costs_half():
    cone = dict(token="cone", category="traffic_cone", x0=40.0, y0=EGO_LANE_Y, speed=0.0, length=0.5, width=0.5)
    m = metrics([cone], states(x0=20.0, v=15.0))
    assert m.nc[0] == 0.5 and m.collision_token[0] == "cone"


def test_being_hit_from_behind_is_not_at_fault():
    chaser = dict(token="chaser", category="vehicle", x0=42.0, y0=EGO_LANE_Y, speed=6.0)
    m = metrics([chaser], states(x0=50.0, v=3.0))  # contact at ≈ 1.46 s, chaser centre behind the rear axle
    assert m.nc[0] == 1.0 and np.isinf(m.collision_time_idx[0])
    # first TTC event (t = 0.6 s, look-ahead 0.9 s): chaser centre 0.8 m behind the rear axle → ignored
    assert m.ttc[0] == 1.0
    # a fast chaser is already past the rear axle at the look-ahead step: TTC counts it as ahead
    fast = dict(token="fast", category="vehicle", x0=38.0, y0=EGO_LANE_Y, speed=15.0)
    m = metrics([fast], states(x0=50.0, v=3.0))
    assert m.nc[0] == 1.0 and m.ttc[0] == 0.0 and m.ttc_time_idx[0] == 0


def test_lateral_hit_counts_only_when_ego_straddles_lanes():
    # a car alongside in L1 drifting into the ego: lateral collision
    side = dict(token="side", category="vehicle", x0=21.5, y0=2.2, speed=10.0, heading=-0.25)
    in_lane = metrics([side], states(x0=20.0, v=10.0))
    straddling = metrics([side], states(x0=20.0, y0=-0.3, v=10.0))  # corners in L1 and L2
    assert in_lane.nc[0] == 1.0
    assert straddling.nc[0] == 0.0


# --- drivable area and driving direction --------------------------------------------------------

def test_a_corner_off_the_road_fails_dac_at_the_right_step():
    m = metrics([], states(v=10.0, dy=-0.5))
    # right corners reach y = -3.5 when the centre is at −2.3515: −1.75 − 0.05·k < −2.3515 → k = 13
    assert m.dac[0] == 0.0 and m.off_road_time_idx[0] == 13
    assert metrics([], states(v=10.0)).dac[0] == 1.0


def test_point_on_an_edge_is_outside():
    index = context().drivable
    inside = points_in_polygons(index, np.array([[10.0, -3.5], [10.0, -3.5 + 1e-9], [0.0, 0.0], [10.0, 0.0]]))
    rb1 = 0
    assert inside[rb1].tolist() == [False, True, False, True]
    lane_l2, lane_l1 = 3, 2
    assert inside[lane_l2, 3] == False and inside[lane_l1, 3] == False  # y = 0 is the L1/L2 edge  # noqa: E712
    assert not is_in_layer(index, np.array([[10.0, 0.0]]), config.INTERSECTION)[0]


@pytest.mark.parametrize("speed,expected", [(10.0, 0.0), (3.0, 0.5), (1.0, 1.0)])
def test_driving_in_the_oncoming_lane(speed, expected):
    m = metrics([], states(y0=5.25, v=speed))
    assert m.ddc[0] == expected
    assert m.dac[0] == 1.0  # the westbound roadblock is drivable
    assert metrics([], states(v=speed)).ddc[0] == 1.0


# --- time to collision --------------------------------------------------------------------------

def test_ttc_ignores_a_stopped_ego_but_not_a_creeping_one():
    oncoming = dict(token="oncoming", category="vehicle", x0=32.0, y0=EGO_LANE_Y, speed=8.0, heading=np.pi)
    stopped, creeping = states(x0=20.0, v=0.0), states(x0=20.0, v=0.01)
    m = metrics([oncoming], stopped, creeping)
    assert m.ttc.tolist() == [1.0, 0.0]
    assert m.nc.tolist() == [1.0, 1.0]  # both count as stopped for NC (≤ 0.05 m/s): not at fault


def test_ttc_flags_a_close_approach_without_collision():
    lead = dict(token="lead", category="vehicle", x0=35.5, y0=EGO_LANE_Y, speed=10.0)
    m = metrics([lead], states(x0=20.0, v=12.0))  # gap 8.95 m closing at 2 m/s: 0.95 m left at 4 s
    assert m.nc[0] == 1.0
    # the 0.9 s projection closes 1.8 m: first reached at t = 3.6 s
    assert m.ttc[0] == 0.0 and m.ttc_time_idx[0] == 36


# --- comfort ------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,expected", [
    (dict(ax=2.3), 1.0), (dict(ax=2.5), 0.0), (dict(ax=-4.0), 1.0), (dict(ax=-4.1), 0.0),
    (dict(yaw_rate=0.9), 1.0), (dict(yaw_rate=1.0), 0.0),
])
def test_comfort_thresholds(kwargs, expected):
    assert metrics([], states(v=10.0, **kwargs)).comfort[0] == expected


# --- progress normalisation and aggregation -----------------------------------------------------

def test_ep_below_the_5m_threshold_is_one_for_valid_proposals():
    progress = np.array([1.0, 2.0, 3.0])
    assert ep_v1(progress, np.array([1.0, 1.0, 0.0])).tolist() == [1.0, 1.0, 0.0]
    m = metrics([], states(v=0.5), states(v=0.5, dy=-1.0))  # 2 m each; the second leaves the road
    s = pooled(np.concatenate([states(v=0.5), states(v=0.5, dy=-1.0)]), context())
    assert m.progress_raw[0] == pytest.approx(2.0) and s.ep.tolist() == [1.0, 0.0]


def test_pool_and_paired_normalisation_differ():
    progress, valid = np.array([10.0, 20.0, 40.0]), np.ones(3)
    assert ep_v1(progress, valid).tolist() == [0.25, 0.5, 1.0]
    assert ep_v1(progress, valid, 30.0).tolist() == [10 / 30, 20 / 30, 1.0]
    assert ep_v1(progress, np.array([1.0, 0.5, 1.0]), 30.0).tolist() == [10 / 30, 10 / 30, 1.0]  # NC 0.5 halves
    assert ep_v1(np.array([3.0]), np.ones(1), 4.0).tolist() == [1.0]  # both ≤ 5 m


def test_pdms_formula():
    m = metrics([], states(v=10.0))
    pdms = PDMS.aggregate({**vars(m), "ep": np.array([0.5])})
    assert pdms[0] == pytest.approx((5 * 0.5 + 5 * 1 + 2 * 1) / 12)
    s = pooled(np.concatenate([states(v=10.0), states(v=5.0)]), context())
    assert s.ep.tolist() == pytest.approx([1.0, 0.5], abs=1e-9) and s.pdms[0] == 1.0


def test_bad_inputs_raise_named_errors():
    with pytest.raises(ShapeError):
        build_batch(np.zeros((2, 40, 11)), context())
    bad = states()
    bad[0, 5, config.X] = np.nan
    with pytest.raises(ShapeError):
        build_batch(bad, context())
    with pytest.raises(ConfigError):
        metric_version("pdms_v3")


def test_point_index_with_more_than_64_polygons_equals_shapely():
    """Two bitmask words: a 10 × 10 checkerboard of rotated squares, plus a ring with a hole."""
    rng = np.random.default_rng(5)
    squares = [shapely.affinity.rotate(shapely.box(i * 10.0, j * 10.0, i * 10.0 + 7.5, j * 10.0 + 7.5), 17 * i + j)
               for i in range(10) for j in range(10)]
    ring = shapely.Point(50.0, 50.0).buffer(40.0).difference(shapely.Point(50.0, 50.0).buffer(20.0))
    polygons = np.empty(101, dtype=object)
    polygons[:] = squares + [ring]
    dmap = DrivableMap(np.array([f"p{i}" for i in range(101)], dtype=object), np.full(101, config.LANE), polygons)
    index = index_drivable_map(dmap, (50.0, 50.0), half_extent=60.0)
    vertices = np.concatenate([shapely.get_coordinates(p) for p in polygons])
    points = np.concatenate([rng.uniform(-20, 120, (30000, 2)), vertices, 0.5 * (vertices[1:] + vertices[:-1])])
    mine = points_in_polygons(index, points)
    official = np.stack([shapely.contains_xy(p, points[:, 0], points[:, 1]) for p in polygons])
    assert index.points.num_words == 2
    assert np.array_equal(mine, official)


def test_projection_on_a_self_approaching_path_with_duplicate_vertices_equals_shapely():
    """Spiral of 1.5 turns with every vertex doubled (lane junctions): ties and far points included."""
    rng = np.random.default_rng(11)
    th = np.linspace(0.0, 3 * np.pi, 300)
    poses = np.column_stack([30 * np.cos(th) + 0.5 * th, 30 * np.sin(th), th + np.pi / 2])
    path = PDMPath.from_poses(np.repeat(poses, 2, axis=0))
    v = path.states[:, :2]
    points = np.concatenate([rng.uniform(-80, 80, (20000, 2)), v, 0.5 * (v[1:] + v[:-1]), [[0.75 * np.pi, 0.0]]])
    official = shapely.line_locate_point(path.linestring, shapely.points(points))
    assert path.project(points).tobytes() == official.tobytes()
