"""Vocabulary import: the field's files (GTRS 10 Hz, WoTE anchors, GoalFlow goal points, plain .npy / .parquet)
become the size-K vocabulary with its 2 Hz poses and the source kept; errors are one line naming the row."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from clear_data.errors import ConfigError, ShapeError
from clear_data.tables import Dataset
from clear_data.trajectory.imports import read_vocabulary_file, scored_rows, upsample_to_10hz
from clear_data.trajectory.tables import read_source_poses, read_vocabulary
from pipelines.cli import main as cli


def gtrs_like(k: int, seed: int = 0) -> np.ndarray:
    """(K, 40, 3) float32 arcs at 10 Hz, t = 0.1 … 4 s, as ``traj_final/{K}.npy`` holds them."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, 41) * 0.1
    speed = rng.uniform(0, 15, (k, 1))
    yaw_rate = rng.uniform(-0.4, 0.4, (k, 1))
    heading = yaw_rate * t
    x = np.cumsum(speed * 0.1 * np.cos(heading), axis=1)
    y = np.cumsum(speed * 0.1 * np.sin(heading), axis=1)
    return np.stack([x, y, heading], axis=-1).astype(np.float32)


def test_gtrs_10hz_file_keeps_rows_4_9_39_and_the_source(tmp_path, capsys):
    source = gtrs_like(300)
    path = tmp_path / "300.npy"
    np.save(path, source)
    root = tmp_path / "ds"
    assert cli(["vocabulary", "--dataset", str(root), "--import", str(path)]) == 0
    assert "K=300 import:300.npy (10 Hz source" in capsys.readouterr().out
    dataset = Dataset(root)
    entries = read_vocabulary(dataset, 300)
    np.testing.assert_array_equal(entries.poses, source[:, 4::5].astype(np.float64))  # t = 0.5 … 4 s
    np.testing.assert_array_equal(scored_rows(10), np.arange(4, 40, 5))
    kept, hz = read_source_poses(dataset, 300)
    assert hz == 10 and np.array_equal(kept, source.astype(np.float64))
    table = dataset.read("vocabulary")
    assert set(table.column("source").to_pylist()) == {"import:300.npy"} and table.column("cluster_size").null_count == 300
    speed0 = np.hypot(source[:, 0, 0], source[:, 0, 1]).astype(np.float64) * 10
    np.testing.assert_allclose(table.column("mean_speed0").to_numpy(), speed0)
    first = dataset.files("vocabulary")[0].read_bytes()
    assert cli(["vocabulary", "--dataset", str(root), "--import", str(path), "--hz", "10"]) == 0
    assert "already complete" in capsys.readouterr().out and dataset.files("vocabulary")[0].read_bytes() == first


def test_goalflow_goal_points_import_with_rate_0(tmp_path, capsys):
    """GoalFlow's cluster_points_{K}_.npy, (K, 3): one pose at t = 4 s, kept as the source (hz 0); the stand-in
    8-pose path ends exactly at the goal."""
    goals = gtrs_like(50, seed=2)[:, -1].astype(np.float64)  # (K, 3)
    path = tmp_path / "cluster_points_50_.npy"
    np.save(path, goals)
    root = tmp_path / "ds"
    assert cli(["vocabulary", "--dataset", str(root), "--import", str(path)]) == 0
    assert "goal points (t = 4 s): goal-DAC labels only" in capsys.readouterr().out
    dataset = Dataset(root)
    kept, hz = read_source_poses(dataset, 50)
    assert hz == 0 and kept.shape == (50, 1, 3) and np.array_equal(kept[:, 0], goals)
    poses = read_vocabulary(dataset, 50).poses
    assert poses.shape == (50, 8, 3) and np.array_equal(poses[:, -1], goals)
    np.testing.assert_allclose(poses[:, 3], goals / 2)  # t = 2 s: halfway along the straight line
    bad = tmp_path / "bad_3.npy"
    np.save(bad, np.array([[0.0, 0.0, 0.0], [1.0, np.nan, 0.0], [2.0, 0.0, 0.0]]))
    assert cli(["vocabulary", "--dataset", str(root), "--import", str(bad)]) == 2
    assert "bad_3.npy: row 1 has non-finite poses" in capsys.readouterr().err
    with pytest.raises(ShapeError, match="--hz 10 does not apply"):
        read_vocabulary_file(path, hz=10)


def test_anchors_npy_and_parquet_with_entry_ids(tmp_path):
    anchors = gtrs_like(20, seed=1)[:, 4::5].astype(np.float64)  # (K, 8, 3) 2 Hz
    np.save(tmp_path / "trajectory_anchors_20.npy", anchors.astype(np.float32))
    two = read_vocabulary_file(tmp_path / "trajectory_anchors_20.npy")
    assert two.source_hz == 2 and np.array_equal(two.source_poses, two.poses)
    order = np.random.default_rng(0).permutation(20)
    pq.write_table(pa.table({"entry_id": pa.array(order), "poses": pa.array(anchors[order].tolist())}), tmp_path / "v.parquet")
    from_parquet = read_vocabulary_file(tmp_path / "v.parquet")
    np.testing.assert_array_equal(from_parquet.poses, anchors)  # rows put back in entry_id order


def test_bad_files_are_named_with_the_row(tmp_path, capsys):
    good = gtrs_like(10)
    cases = {"nan.npy": np.where(np.arange(10)[:, None, None] == 7, np.nan, good),
             "degrees.npy": good * np.array([1, 1, 60], np.float32),
             "poses.npy": good[:, :30]}
    for name, array in cases.items():
        np.save(tmp_path / name, array)
    with pytest.raises(ShapeError, match="row 7 has non-finite"):
        read_vocabulary_file(tmp_path / "nan.npy")
    with pytest.raises(ShapeError, match="radians"):
        read_vocabulary_file(tmp_path / "degrees.npy")
    with pytest.raises(ShapeError, match="30 poses per entry"):
        read_vocabulary_file(tmp_path / "poses.npy")
    np.save(tmp_path / "ok.npy", good)
    with pytest.raises(ShapeError, match="--hz 2 over 4 s needs 8"):
        read_vocabulary_file(tmp_path / "ok.npy", hz=2)
    (tmp_path / "ok.pkl").write_bytes(b"x")
    with pytest.raises(ConfigError, match="unknown format"):
        read_vocabulary_file(tmp_path / "ok.pkl")
    argv = ["vocabulary", "--dataset", str(tmp_path / "ds"), "--import", str(tmp_path / "ok.npy"), "--size", "4096"]
    assert cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds 10 entries" in err


def test_16384_entries_import_in_bounded_memory(tmp_path):
    """A ZTRS-sized file is memory-mapped and read in chunks: Python-side peak stays near the table's own size."""
    import tracemalloc

    path = tmp_path / "16384.npy"
    np.save(path, gtrs_like(16384, seed=2))
    tracemalloc.start()
    vocab = read_vocabulary_file(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(vocab) == 16384 and vocab.source_poses.shape == (16384, 40, 3)
    assert peak < 40e6, peak  # the float64 source (15.7 MB) + 2 Hz poses + one chunk, not several copies


def test_upsampled_2hz_vocabulary_samples_back_exactly():
    poses = gtrs_like(50, seed=3)[:, 4::5].astype(np.float64)
    ten = upsample_to_10hz(poses)
    assert ten.shape == (50, 40, 3)
    np.testing.assert_array_equal(ten[:, 4::5], poses)
    np.testing.assert_allclose(ten[:, 0, :2], 0.2 * poses[:, 0, :2])  # t = 0.1 s: a fifth of the way to t = 0.5 s
    np.testing.assert_allclose(ten[:, 6, :2], 0.6 * poses[:, 0, :2] + 0.4 * poses[:, 1, :2])  # t = 0.7 s
    assert np.isfinite(ten).all() and (np.abs(ten[..., 2]) <= np.pi).all()


def test_kmeans_vocabulary_records_its_source(pipeline_dataset):
    table = pipeline_dataset.read("vocabulary", columns=["poses", "source", "source_hz", "source_poses"])
    assert set(table.column("source").to_pylist()) == {"kmeans"} and set(table.column("source_hz").to_pylist()) == {2}
    assert table.column("poses").to_pylist() == table.column("source_poses").to_pylist()
