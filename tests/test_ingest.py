"""Ingest: field-by-field round trips, schema enforcement, bad inputs, resume, byte-identical reruns."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from clear_data.errors import SchemaError
from clear_data.geometry import absolute_to_relative, yaw_from_quaternion
from clear_data.navsim.log import load_pickle, read_log
from clear_data.navsim.scenes import SceneFilter, cut_scenes
from clear_data.tables import Dataset
from pipelines.cli import main as cli
from pipelines.ingest import IngestConfig, run


def _logs(world: Path) -> list[Path]:
    return sorted((world / "navsim_logs").rglob("*.pkl"))


def _ingest(logs_dir: Path, maps: Path, out: Path, **kw):
    return run(IngestConfig(logs_dir, maps, out, progress=False, **kw))


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.parquet"))}


def _round_trip(log_path: Path, dataset: Dataset):
    frames_raw = load_pickle(log_path)
    log_name = frames_raw[0]["log_name"]
    split = log_path.parent.name
    frames = dataset.read_shard("frames", log_name, {"split": split}).to_pylist()
    agents = dataset.read_shard("agents", log_name, {"split": split}).to_pylist()
    lights = dataset.read_shard("traffic_lights", log_name, {"split": split}).to_pylist()
    assert len(frames) == len(frames_raw)
    k = 0
    for i, (raw, row) in enumerate(zip(frames_raw, frames)):
        assert row["frame_token"] == raw["token"] and row["timestamp_us"] == raw["timestamp"]
        assert row["map_location"] == raw["map_location"] and row["scene_token_field"] == raw["scene_token"]
        np.testing.assert_array_equal(row["ego2global_translation"], np.asarray(raw["ego2global_translation"], float))
        np.testing.assert_array_equal(row["ego2global_rotation"], np.asarray(raw["ego2global_rotation"], float))
        np.testing.assert_array_equal(row["ego_dynamic_state"], np.asarray(raw["ego_dynamic_state"], float))
        np.testing.assert_array_equal(row["ego_velocity"], np.asarray(raw["ego_dynamic_state"][:2], np.float32))
        np.testing.assert_array_equal(row["driving_command"], np.asarray(raw["driving_command"]))
        assert row["roadblock_ids"] == [str(r) for r in raw["roadblock_ids"]]
        yaw = yaw_from_quaternion(np.asarray(raw["ego2global_rotation"], float))
        assert row["ego_pose"] == [raw["ego2global_translation"][0], raw["ego2global_translation"][1], yaw]
        anns = raw["anns"]
        n = len(anns["gt_names"])
        assert row["num_agents"] == n
        for j in range(n):
            a = agents[k + j]
            assert a["frame_token"] == raw["token"] and a["frame_index"] == i
            assert a["track_token"] == anns["track_tokens"][j] and a["instance_token"] == anns["instance_tokens"][j]
            assert a["category"] == anns["gt_names"][j]
            np.testing.assert_array_equal(a["box"], np.asarray(anns["gt_boxes"][j], float))
            np.testing.assert_array_equal(a["velocity"], np.asarray(anns["gt_velocity_3d"][j], float))
            c, s = np.cos(yaw), np.sin(yaw)
            x, y = anns["gt_boxes"][j][0], anns["gt_boxes"][j][1]
            assert a["global_x"] == pytest.approx(raw["ego2global_translation"][0] + c * x - s * y, abs=1e-9)
            assert a["global_y"] == pytest.approx(raw["ego2global_translation"][1] + s * x + c * y, abs=1e-9)
        k += n
        for c_id, red in raw["traffic_lights"]:
            assert {"frame_token": raw["token"], "lane_connector_id": str(c_id), "is_red": bool(red)}.items() <= \
                next(l for l in lights if l["frame_token"] == raw["token"] and l["lane_connector_id"] == str(c_id)).items()
    assert k == len(agents)


def test_round_trip_synthetic(world, world_dataset):
    for path in _logs(world):
        _round_trip(path, world_dataset)


def test_round_trip_conformance(set_a, set_a_dataset):
    for path in sorted((set_a / "navsim_logs").rglob("*.pkl")):
        _round_trip(path, set_a_dataset)
    # the expert future equals the official HumanAgent trajectory
    closed = {r["scene_token"]: r for r in pq.read_table(set_a / "pdm_closed.parquet").to_pylist()}
    scenes = set_a_dataset.read("scenes").to_pylist()
    assert {s["scene_token"] for s in scenes} == set(closed)
    for s in scenes:
        np.testing.assert_allclose(s["future_poses"], closed[s["scene_token"]]["human_future"], atol=1e-12)


def test_scene_cutting_matches_navsim(world):
    path = _logs(world)[0]
    log = read_log(path)
    windows = cut_scenes(log, SceneFilter())
    expected = [i + 3 for i in range(0, log.num_frames - 13) if log.roadblock_ids[i + 3]]
    assert [w.current for w in windows] == expected
    every14 = cut_scenes(log, SceneFilter(frame_interval=None))
    assert [w.start for w in every14] == [s for s in range(0, log.num_frames - 13, 14) if log.roadblock_ids[s + 3]]


def test_scenes_table_fields(world, world_dataset):
    path = _logs(world)[0]
    log = read_log(path)
    scenes = world_dataset.read_shard("scenes", log.log_name, {"split": path.parent.name}).to_pylist()
    assert scenes
    for s in scenes:
        cur = s["frame_index"]
        assert s["frame_tokens"] == log.token[cur - 3 : cur + 11].tolist()
        np.testing.assert_array_equal(s["future_poses"], absolute_to_relative(log.ego_pose[cur + 1 : cur + 9], log.ego_pose[cur]))
        np.testing.assert_array_equal(s["history_poses"][-1], [0.0, 0.0, 0.0])
        assert s["roadblock_ids"] == log.roadblock_ids[cur]


def test_declared_schema_enforced_on_write_and_read(world_dataset, tmp_path):
    scenes = world_dataset.read("scenes")
    bad = scenes.drop_columns(["split"]).set_column(2, "log_name", pa.array(range(scenes.num_rows), pa.int64()))
    writer = Dataset(tmp_path).begin("ingest", "x")
    with pytest.raises(SchemaError, match="log_name"):
        writer.write("scenes", bad, {"split": "s"})
    short = scenes.drop_columns(["split"]).select(list(range(5)))
    with pytest.raises(SchemaError, match="missing"):
        writer.write("scenes", short, {"split": "s"})
    # a drifted shard on disk (extra column) is refused on read
    drifted = tmp_path / "drift"
    shutil.copytree(world_dataset.root, drifted)
    victim = Dataset(drifted).files("agents")[0]
    table = pq.read_table(victim)
    pq.write_table(table.append_column("surprise", pa.array(np.zeros(table.num_rows))), victim)
    with pytest.raises(SchemaError, match="changed on disk"):
        Dataset(drifted).read("agents")
    assert cli(["sql", "--dataset", str(drifted), "SELECT count(*) FROM agents"]) == 2


def _bad_world(world: Path, tmp_path: Path) -> tuple[Path, list[Path]]:
    logs = tmp_path / "navsim_logs" / "mini"
    logs.mkdir(parents=True)
    good = _logs(world)
    for p in good:
        shutil.copy(p, logs / p.name)
    return logs, good


@pytest.mark.parametrize("case", ["truncated", "garbage", "missing_key", "wrong_shape", "unknown_location", "camera"])
def test_bad_input_named_error_others_land(world, tmp_path, case, capsys):
    logs, good = _bad_world(world, tmp_path)
    victim = logs / good[0].name
    frames = load_pickle(victim)
    token = frames[5]["token"]
    if case == "truncated":
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
        expect = "not a readable log pickle"
    elif case == "garbage":
        victim.write_bytes(b"\x00not a pickle at all" * 10)
        expect = "not a readable log pickle"
    else:
        if case == "missing_key":
            del frames[5]["ego_dynamic_state"]
            expect = f"frame {token}, field 'ego_dynamic_state': missing key"
        elif case == "wrong_shape":
            frames[5]["anns"]["gt_boxes"] = np.zeros((len(frames[5]["anns"]["gt_names"]), 6))
            expect = f"frame {token}, field 'anns.gt_boxes': expected shape"
        elif case == "camera":
            frames[5]["cams"]["CAM_F0"]["cam_intrinsic"] = np.eye(2)
            expect = f"frame {token}, field 'cams.CAM_F0.cam_intrinsic': expected a finite array of shape (3, 3)"
        else:
            for f in frames:
                f["map_location"] = "us-ca-atlantis"
            expect = "unknown nuPlan map location"
        victim.write_bytes(pickle.dumps(frames))
    out = tmp_path / "ds"
    code = cli(["ingest", "--navsim-logs", str(logs), "--maps-root", str(world / "maps"), "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 1
    assert f"FAILED {victim.stem}" in printed and expect in printed and str(victim) in printed
    landed = {p.stem for p in Dataset(out).files("scenes")}
    assert landed == {p.stem for p in good[1:]}
    failures = Dataset(out).read("failures").to_pylist()  # recorded like every other stage's failures
    assert [(f["stage"], f["shard"], f["scene_token"]) for f in failures] == [("ingest", victim.stem, None)]
    assert expect in failures[0]["error"]
    assert cli(["ingest", "--navsim-logs", str(logs), "--maps-root", str(world / "maps"), "--out", str(out)]) == 1  # still failed
    assert "already complete" in capsys.readouterr().out


def test_missing_map_location_is_a_named_failure(world, tmp_path, capsys):
    maps = tmp_path / "maps"
    shutil.copytree(world / "maps", maps)
    location = read_log(_logs(world)[0]).map_location
    for gpkg in (maps / location).rglob("map.gpkg"):
        gpkg.unlink()
    code = cli(["ingest", "--navsim-logs", str(world / "navsim_logs"), "--maps-root", str(maps), "--out", str(tmp_path / "ds")])
    printed = capsys.readouterr().out
    assert code == 1 and f"map location {location!r} is not under --maps-root" in printed


def test_zero_scenes_is_an_error(world, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli(["ingest", "--navsim-logs", str(empty), "--maps-root", str(world / "maps"), "--out", str(tmp_path / "a")]) == 2
    logs, good = _bad_world(world, tmp_path)
    for p in logs.iterdir():
        frames = load_pickle(p)
        for f in frames:
            f["roadblock_ids"] = []
        p.write_bytes(pickle.dumps(frames))
    assert cli(["ingest", "--navsim-logs", str(logs), "--maps-root", str(world / "maps"), "--out", str(tmp_path / "b")]) == 2
    assert "zero scenes" in capsys.readouterr().err


def test_resume_after_crash_and_byte_identical(world, tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    assert _ingest(world / "navsim_logs", world / "maps", first).exit_code == 0
    reference = _tree_bytes(first)
    # simulated crash: one shard killed while staged (no marker, a file left in staging), another shard's file truncated
    markers = sorted((first / "_markers" / "ingest").glob("*.json"))
    markers[0].unlink()
    victim = Dataset(first).files("agents")[-1]
    victim.write_bytes(victim.read_bytes()[:100])
    staged = first / "_staging" / "ingest" / markers[0].stem / "agents"
    staged.mkdir(parents=True)
    (staged / "leftover.parquet").write_bytes(b"partial")
    summary = _ingest(world / "navsim_logs", world / "maps", first)
    assert summary.logs.count("done") == 2 and summary.logs.count("skipped") == len(summary.logs.results) - 2
    assert _tree_bytes(first) == reference
    # an independent run into a fresh directory gives the same bytes
    _ingest(world / "navsim_logs", world / "maps", second, workers=2)
    assert _tree_bytes(second) == reference


def test_split_from_folder_or_flag(world, tmp_path):
    split_dir = next(iter((world / "navsim_logs").iterdir()))
    _ingest(split_dir, world / "maps", tmp_path / "a")
    assert {p.parent.name for p in Dataset(tmp_path / "a").files("scenes")} == {f"split={split_dir.name}"}
    _ingest(world / "navsim_logs", world / "maps", tmp_path / "b", split="trainval")
    assert {p.parent.name for p in Dataset(tmp_path / "b").files("scenes")} == {"split=trainval"}


def test_sql_info_and_polars(world_dataset, capsys):
    import polars as pl

    assert cli(["sql", "--dataset", str(world_dataset.root), "SELECT count(*) AS n FROM scenes"]) == 0
    n = int(capsys.readouterr().out.split("│")[-2].strip())
    lazy = pl.scan_parquet(str(world_dataset.root / "scenes" / "**" / "*.parquet"), hive_partitioning=True)
    assert lazy.select(pl.len()).collect().item() == n
    assert cli(["info", "--dataset", str(world_dataset.root)]) == 0
    info = capsys.readouterr().out
    assert "scenes  v2" in info and "future_poses" in info and "map_lanes" in info


def test_cameras_table_finds_the_images_and_names_the_missing(image_world, tmp_path, capsys):
    world = tmp_path / "world"
    shutil.copytree(image_world, world)
    out = tmp_path / "ds"
    assert cli(["ingest", "--navsim-logs", str(world / "navsim_logs"), "--maps-root", str(world / "maps"),
                "--out", str(out)]) == 0
    cameras = Dataset(out).read("cameras")
    frames = Dataset(out).read("frames")
    assert cameras.num_rows == 8 * frames.num_rows  # every camera entry of every frame, rendered or not
    rows = [r for r in cameras.to_pylist() if r["camera"] in ("CAM_F0", "CAM_L0", "CAM_R0")]
    assert all(r["image_exists"] and Path(r["image_path"]).is_file() for r in rows)
    assert not any(r["image_exists"] for r in cameras.to_pylist() if r["camera"] == "CAM_B0")
    log = load_pickle(_logs(world)[0])
    first = next(r for r in rows if r["frame_token"] == log[0]["token"] and r["camera"] == "CAM_F0")
    assert np.array_equal(np.array(first["cam_intrinsic"]), log[0]["cams"]["CAM_F0"]["cam_intrinsic"])
    assert first["image_path"] == str((world / "sensor_blobs" / "synthetic" / first["data_path"]).resolve())
    printed = capsys.readouterr().out
    assert f"{len(rows)} of {cameras.num_rows} camera images present" in printed

    Path(first["image_path"]).unlink()  # an image vanishes: that log's shard is redone, the other kept
    assert cli(["ingest", "--navsim-logs", str(world / "navsim_logs"), "--maps-root", str(world / "maps"),
                "--out", str(out)]) == 0
    assert "1 written, 1 already complete" in capsys.readouterr().out
    again = {(r["frame_token"], r["camera"]): r["image_exists"] for r in Dataset(out).read("cameras").to_pylist()}
    assert again[(first["frame_token"], "CAM_F0")] is False
    assert sum(again.values()) == len(rows) - 1
