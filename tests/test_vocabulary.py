"""k-means vocabulary: recovers planted clusters, deterministic, heading-safe; the stage writes a valid table."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from clear_data.errors import NoDataError
from clear_data.trajectory.kinematic import sample_trajectories
from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_data.trajectory.vocabulary import (
    KMeansConfig,
    assign,
    build_vocabulary,
    features_to_poses,
    kmeans,
    trajectory_features,
)


def planted(n_per: int = 100, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Five well-separated prototypes (straight fast/slow, left, right, stop) plus 5 cm noise."""
    t = np.arange(1, 9) * 0.5
    protos = np.stack([
        np.stack([10 * t, 0 * t, 0 * t], -1),
        np.stack([4 * t, 0 * t, 0 * t], -1),
        np.stack([6 * t, 0.4 * t**2, 0.15 * t], -1),
        np.stack([6 * t, -0.4 * t**2, -0.15 * t], -1),
        np.zeros((8, 3)),
    ])  # (5, 8, 3)
    rng = np.random.default_rng(seed)
    poses = np.repeat(protos, n_per, axis=0) + rng.normal(0, 0.05, (5 * n_per, 8, 3))
    return poses, protos


def test_recovers_planted_clusters():
    poses, protos = planted()
    vocab = build_vocabulary(poses, KMeansConfig(size=5, seed=3))
    assert sorted(vocab.cluster_size.tolist()) == [100] * 5
    dist = np.linalg.norm(vocab.poses[:, None, :, :2] - protos[None, :, :, :2], axis=-1).max(axis=-1)  # (K, 5)
    assert (dist.min(axis=1) < 0.05).all() and len(set(dist.argmin(axis=1).tolist())) == 5
    assert vocab.converged
    np.testing.assert_array_equal(np.bincount(vocab.labels, minlength=5), vocab.cluster_size)


def test_same_seed_same_bits():
    sample = sample_trajectories(3000, seed=5)
    config = KMeansConfig(size=64, seed=11, max_iter=10)
    a = build_vocabulary(sample.poses, config)
    b = build_vocabulary(sample.poses, config)
    assert a.poses.tobytes() == b.poses.tobytes()
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.cluster_size.min() >= 1 and a.cluster_size.sum() == 3000


def test_lloyd_lowers_inertia():
    sample = sample_trajectories(3000, seed=6)
    feats = trajectory_features(sample.poses, 2.0)
    one = kmeans(feats, KMeansConfig(size=64, max_iter=1))
    many = kmeans(feats, KMeansConfig(size=64, max_iter=20))
    assert many.inertia < 0.95 * one.inertia


def test_assign_matches_brute_force():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 32))
    c = rng.normal(size=(17, 32))
    labels, dist = assign(x, c, chunk_elements=50)  # several chunks
    brute = ((x[:, None] - c[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(labels, brute.argmin(1))
    np.testing.assert_allclose(dist, brute.min(1), rtol=1e-9)


def test_headings_near_pi_average_to_pi_not_zero():
    poses = np.zeros((20, 8, 3))
    poses[..., 0] = -np.arange(1, 9) * 0.5  # driving "backwards" in the frame is irrelevant here
    poses[:10, :, 2] = np.pi - 0.01
    poses[10:, :, 2] = -np.pi + 0.01
    feats = trajectory_features(poses, 2.0)
    centroid = features_to_poses(feats.mean(axis=0, keepdims=True), 2.0)
    assert abs(abs(centroid[0, 0, 2]) - np.pi) < 1e-9
    # and they are near neighbours in feature space (0.02 rad apart), not 2π apart
    assert np.linalg.norm(feats[0] - feats[10]) == pytest.approx(np.sqrt(8) * 2 * 2.0 * np.sin(0.01))


def test_too_few_distinct_trajectories():
    poses = np.zeros((50, 8, 3))
    poses[25:, :, 0] = 1.0
    with pytest.raises(NoDataError, match="2 distinct"):
        build_vocabulary(poses, KMeansConfig(size=3))


def test_stage_writes_declared_table_from_the_generative_logs(set_a_dataset, tmp_path):
    from clear_data.splits import read_splits
    from clear_data.tables import Dataset
    from clear_data.trajectory.experts import read_expert_futures
    from pipelines.split import SplitConfig
    from pipelines.split import run as split
    from pipelines.vocabulary import VocabularyConfig, run

    root = tmp_path / "ds"
    shutil.copytree(set_a_dataset.root, root)
    config = VocabularyConfig(root, size=4, seed=1)
    with pytest.raises(NoDataError, match="clear-data split"):
        run(config)
    split(SplitConfig(root))
    summary = run(config)
    dataset = Dataset(root)
    generative = read_expert_futures(dataset, logs=read_splits(dataset).logs("generative"))
    table = dataset.read("vocabulary")
    assert table.num_rows == 4 and set(table.column("size").to_pylist()) == {4}
    assert sum(table.column("cluster_size").to_pylist()) == summary.trajectories == len(generative) < 14
    assert set(table.column("maneuver").to_pylist()) <= set(MANEUVER_NAMES)
    path = dataset.files("vocabulary")[0]
    first = path.read_bytes()
    assert run(config).skipped and path.read_bytes() == first  # current: not redone
    dataset.retract("vocabulary", "k4")
    assert not path.exists() and not run(config).skipped
    assert path.read_bytes() == first  # built again from the same inputs: the same bytes
    assert "vocabulary_k4" in dataset.manifest()["stages"]
    with pytest.raises(NoDataError):
        run(VocabularyConfig(root, size=4096))

