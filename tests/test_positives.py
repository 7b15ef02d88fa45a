"""Positive sets: every positive is feasible under the scorer, FPS spreads them, the expert anchor is
stored per scene, infeasible scenes are flagged, failures recorded, reruns give the same bytes.

The world fixture's fastest and its stationary log get a metric cache for only their first scenes
(the rest then have none and must show up in ``failures``), plus two vocabularies: 64 entries
k-means'd from kinematic rollouts, and 8 reversing entries that no scene starting at rest can admit
(a moving ego still brakes forward under the tracker, so reversing entries do make progress there).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from clear_data.errors import ConfigError, NoDataError, ShapeError
from clear_data.positives import (
    AdmissionScores,
    AdmissionThresholds,
    ScenePositives,
    admission_gates,
    farthest_point_sampling,
    mean_waypoint_distance,
)
from clear_data.tables import Dataset
from tests.conftest import commit_metric_cache, commit_vocabulary

MOVING_SCENES, STATIONARY_SCENES = 4, 2
CACHED_SCENES = MOVING_SCENES + STATIONARY_SCENES
P = 8
STAGE = "positives"


def _copy(dataset: Dataset, tmp_path, name: str) -> Dataset:
    root = tmp_path / name
    shutil.copytree(dataset.root, root)
    return Dataset(root)


@pytest.fixture(scope="module")
def base(world_dataset, tmp_path_factory):
    """(dataset, {log: split}, cached tokens): metric cache for the first scenes of the fastest log and of
    the slowest (stationary) log; the third log has none. Two vocabularies: K = 64 and K = 8 reversing."""
    from clear_data.maps.api import load_map_api
    from clear_data.navsim.stage import log_shards
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.versions import PDMS
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.vocabulary import KMeansConfig, Vocabulary, build_vocabulary

    dataset = _copy(world_dataset, tmp_path_factory.mktemp("positives"), "ds")
    splits = {log: split for log, (split, _) in log_shards(dataset).items()}
    scenes = dataset.read("scenes", columns=["log_name", "scene_token", "ego_velocity"]).to_pylist()
    speed = {log: np.mean([np.hypot(*r["ego_velocity"]) for r in scenes if r["log_name"] == log]) for log in splits}
    moving, stationary = max(speed, key=speed.get), min(speed, key=speed.get)
    assert speed[moving] > 5.0 and speed[stationary] < 0.5, f"fixture world changed: mean speeds {speed}"
    cached = set()
    for log, count in ((moving, MOVING_SCENES), (stationary, STATIONARY_SCENES)):
        tokens = sorted(r["scene_token"] for r in scenes if r["log_name"] == log)[:count]
        inputs = log_scene_inputs(dataset, splits[log], log, set(tokens))
        commit_metric_cache(dataset, PDMS, log, [PDMS.build_cache(s, load_map_api(dataset, s.map_location))[0] for s in inputs])
        cached |= set(tokens)

    sample = sample_trajectories(2000, seed=3)
    vocab = build_vocabulary(sample.poses, KMeansConfig(size=64, seed=0, max_iter=10))
    commit_vocabulary(dataset, vocab, sample.speed0, 64)
    t = 0.5 * np.arange(1, 9)
    back = np.zeros((8, 8, 3))
    back[:, :, 0] = -np.linspace(0.5, 4.0, 8)[:, None] * t  # reversing at 0.5 … 4 m/s
    back[:, :, 1] = np.linspace(-0.2, 0.2, 8)[:, None] * t
    reversing = Vocabulary(back, np.ones(8, np.int64), np.arange(8), 0.0, 1, True)
    commit_vocabulary(dataset, reversing, np.ones(8), 8)
    return dataset, {moving: splits[moving], stationary: splits[stationary]}, cached


@pytest.fixture(scope="module")
def computed(base, tmp_path_factory):
    """``base`` after the stage with the default (largest, K = 64) vocabulary and P = 8."""
    from pipelines.positives import PositivesConfig, run

    dataset, logs, cached = base
    dataset = _copy(dataset, tmp_path_factory.mktemp("computed"), "ds")
    summary = run(PositivesConfig(dataset.root, max_positives=P, progress=False, logs=frozenset(logs)))
    return dataset, logs, cached, summary


def _read(dataset, table, logs, part="split"):
    rows = []
    for log, split in logs.items():
        rows += dataset.read_shard(table, log, {part: split if part == "split" else STAGE}).to_pylist()
    return rows


def _vocabulary(dataset, size):
    from clear_data.trajectory.tables import read_vocabulary

    return read_vocabulary(dataset, size)


# -- pure pieces --------------------------------------------------------------------------------
def test_fps_guarantee_on_random_points():
    rng = np.random.default_rng(0)
    poses = rng.normal(0, 5, (300, 8, 3))
    picks, radii, cover = farthest_point_sampling(poses, 12, start=7)
    assert picks[0] == 7 and len(set(picks.tolist())) == 12 and np.isnan(radii[0])
    assert (np.diff(radii[1:]) <= 0).all()  # radii non-increasing
    chosen = poses[picks]
    pair = np.array([mean_waypoint_distance(chosen, c) for c in chosen])  # (12, 12)
    pair[np.diag_indices(12)] = np.inf
    nearest = np.min([mean_waypoint_distance(poses, c) for c in chosen], axis=0)  # (300,)
    assert cover == pytest.approx(nearest.max())
    assert pair.min() >= radii[-1] >= cover > 0
    same = farthest_point_sampling(poses, 12, start=7)
    assert same[0].tobytes() == picks.tobytes() and same[1].tobytes() == radii.tobytes()


def test_fps_cover_is_within_twice_the_best_k_subset():
    """Gonzalez's bound, by brute force: from any start, the FPS cover radius is at most twice the smallest cover
    radius of any k-subset (mean waypoint distance is a metric)."""
    import itertools

    rng = np.random.default_rng(0)
    centres, spread = np.array([[0, 0], [30, 0], [0, 40], [60, 60]], float), np.array([0.5, 2.0, 4.0, 8.0])
    cluster = np.repeat(np.arange(4), 4)  # four clusters of four, each wider than the last
    poses = np.zeros((16, 8, 3))
    poses[..., :2] = centres[cluster][:, None] + rng.normal(0, 1, (16, 8, 2)) * spread[cluster][:, None, None]
    distance = np.stack([mean_waypoint_distance(poses, p) for p in poses])  # (16, 16)
    for k in (3, 4, 5):
        best = min(distance[:, list(subset)].min(axis=1).max() for subset in itertools.combinations(range(16), k))
        for start in range(16):
            _, _, cover = farthest_point_sampling(poses, k, start=start)
            assert best <= cover <= 2 * best, (k, start, cover, best)


def test_fps_planted_clusters_one_pick_each():
    centres = np.array([[0, 0], [50, 0], [0, 50], [50, 50]], float)
    rng = np.random.default_rng(1)
    poses = np.zeros((40, 8, 3))
    poses[..., :2] = np.repeat(centres, 10, axis=0)[:, None, :] + rng.normal(0, 0.3, (40, 8, 2))
    picks, _, cover = farthest_point_sampling(poses, 4, start=13)
    assert sorted((picks // 10).tolist()) == [0, 1, 2, 3] and cover < 2.0


def test_fps_stops_at_duplicates_and_takes_all_when_few():
    poses = np.zeros((5, 8, 3))
    poses[3:, :, 0] = 1.0  # two distinct trajectories, each repeated
    picks, radii, cover = farthest_point_sampling(poses, 4, start=0)
    assert picks.tolist() == [0, 3] and radii[1] == pytest.approx(1.0) and cover == 0.0
    with pytest.raises(ShapeError):
        farthest_point_sampling(poses, 4, start=5)
    with pytest.raises(ShapeError):
        farthest_point_sampling(np.zeros((0, 8, 3)), 4, start=0)


def test_admission_gates_thresholds_and_nan():
    scores = AdmissionScores(nc=np.array([1, 0.5, 1, 1, np.nan]), dac=np.array([1, 1, 0, 1, 1]),
                             ddc=np.array([1, 1, 1, 0.5, 1]), ep=np.ones(5), ttc=np.ones(5), score=np.ones(5),
                             progress_m=np.array([2.0, 2, 2, 2, 2]))
    assert admission_gates(scores, AdmissionThresholds()).all(axis=0).tolist() == [True, False, False, False, False]
    lenient = AdmissionThresholds(min_nc=0.5, min_ddc=0.5)
    assert admission_gates(scores, lenient).all(axis=0).tolist() == [True, True, False, True, False]
    scores = AdmissionScores(**{**scores.__dict__, "progress_m": np.array([0.0, 1e-9, 3, 3, 3])})
    assert admission_gates(scores, AdmissionThresholds()).all(axis=0)[:2].tolist() == [False, False]  # nc 0.5 on row 1
    assert admission_gates(scores, lenient)[3].tolist() == [False, True, True, True, True]  # strict progress > 0
    with pytest.raises(ConfigError, match="min_dac"):
        AdmissionThresholds(min_dac=float("nan"))


def test_scene_positives_checks_shapes():
    with pytest.raises(ShapeError, match="poses"):
        ScenePositives("s", np.zeros((2, 8, 3)), np.zeros((8, 3)), np.arange(3), np.array(["a"] * 3, dtype=object))
    empty = ScenePositives("s", np.zeros((0, 8, 3)), np.zeros((8, 3)), np.zeros(0, np.int64), np.zeros(0, dtype=object))
    assert len(empty) == 0


# -- the stage ----------------------------------------------------------------------------------
def test_every_positive_is_feasible_and_matches_a_rescoring(computed):
    from clear_data.pdm.cache.table import caches_from_table
    from clear_data.pdm.scoring.evaluate import score_candidates
    from clear_data.pdm.versions import PDMS
    from clear_data.positives import load_positives

    dataset, logs, cached, summary = computed
    vocab = _vocabulary(dataset, 64)
    sets = {r["scene_token"]: r for r in _read(dataset, "positive_sets", logs)}
    rows = _read(dataset, "positives", logs)
    loaded = {k: v for log, split in logs.items() for k, v in load_positives(dataset, split, log).items()}
    assert set(loaded) == set(sets) == cached
    diverse_scenes = 0
    caches = [c for log, split in logs.items() for c in caches_from_table(dataset.read_shard("metric_cache_v1", log, {"split": split}))]
    for cache in caches:
        token = cache.scene_token
        scored = score_candidates(PDMS, cache, vocab.poses)  # (64,) the test's own scoring of the whole vocabulary
        feasible = np.flatnonzero((scored.dac == 1) & (scored.nc == 1) & (scored.ddc == 1) & (scored.progress_m > 0))
        got = loaded[token]
        assert sets[token]["feasible"] == len(feasible) and sets[token]["kept"] == len(got) == min(P, len(feasible))
        assert set(got.entry_ids.tolist()) <= set(feasible.tolist())
        np.testing.assert_array_equal(got.poses, vocab.poses[got.entry_ids])
        assert got.maneuver.tolist() == vocab.maneuver[got.entry_ids].tolist()
        # the stored sub-scores are the ones that admitted each entry
        stored = [r for r in rows if r["scene_token"] == token and r["kind"] == "positive"]
        for name, column in (("nc", "nc"), ("dac", "dac"), ("ddc", "ddc"), ("ep", "ep"), ("ttc", "ttc"), ("score", "pdms"),
                             ("progress_m", "progress_m")):
            assert [r[name] for r in stored] == scored[column][got.entry_ids].tolist()  # same bits
        assert {r["metric"] for r in stored} == {"pdms"}
        # re-scoring the positives alone gives the same verdict (EP pairs with PDM-Closed only)
        again = score_candidates(PDMS, cache, got.poses)
        assert (again.dac == 1).all() and (again.nc == 1).all() and (again.ddc == 1).all() and (again.progress_m > 0).all()
        # diversity: picks are farther apart than the cover radius that every feasible entry is within
        picks = got.poses
        nearest = np.min([mean_waypoint_distance(vocab.poses[feasible], p) for p in picks], axis=0)
        cover = sets[token]["cover_radius_m"]
        assert cover == pytest.approx(nearest.max(), abs=1e-12)
        radii = [r["fps_distance_m"] for r in stored]
        assert radii[0] is None and all(a >= b for a, b in zip(radii[1:], radii[2:]))
        if len(feasible) > P:
            diverse_scenes += 1
            pair = np.array([mean_waypoint_distance(picks, p) for p in picks])
            pair[np.diag_indices(len(picks))] = np.inf
            assert pair.min() >= radii[-1] >= cover > 0
        else:
            assert cover == 0.0
    assert diverse_scenes >= 1  # the bound was exercised on at least one scene
    assert summary.scenes == CACHED_SCENES and summary.min_kept == min(r["kept"] for r in sets.values())
    assert summary.mean_kept == pytest.approx(np.mean([r["kept"] for r in sets.values()]))


def test_expert_row_per_scene(computed):
    from clear_data.positives import load_positives

    dataset, logs, cached, _ = computed
    experts = [r for r in _read(dataset, "positives", logs) if r["kind"] == "expert"]
    assert sorted(r["scene_token"] for r in experts) == sorted(cached)
    scenes = {r["scene_token"]: r for r in _read(dataset, "scenes", logs)}
    sets = {r["scene_token"]: r for r in _read(dataset, "positive_sets", logs)}
    for r in experts:
        assert r["poses"] == scenes[r["scene_token"]]["future_poses"] and r["maneuver"] == scenes[r["scene_token"]]["maneuver"]
        assert r["entry_id"] is None and r["fps_rank"] is None
        admitted = r["nc"] == 1 and r["dac"] == 1 and r["ddc"] == 1 and r["progress_m"] > 0
        assert r["feasible"] == admitted == sets[r["scene_token"]]["expert_feasible"]
    for log, split in logs.items():
        for token, got in load_positives(dataset, split, log).items():
            np.testing.assert_array_equal(got.expert, np.array(scenes[token]["future_poses"]))


def test_scenes_without_metric_cache_are_failures(computed):
    dataset, logs, cached, summary = computed
    failures = _read(dataset, "failures", logs, part="stage")
    all_tokens = {r["scene_token"] for r in _read(dataset, "scenes", logs)}
    assert {f["scene_token"] for f in failures} == all_tokens - cached and len(all_tokens) > len(cached)
    assert {f["error_type"] for f in failures} == {"SceneError"}
    assert summary.failed_scenes == len(all_tokens - cached)


def test_no_feasible_entry_is_flagged_and_counted(computed, tmp_path):
    from clear_data.positives import load_positives
    from pipelines.positives import PositivesConfig, run

    dataset, logs, cached, _ = computed
    stationary = list(logs)[1]
    part = {stationary: logs[stationary]}
    dataset = _copy(dataset, tmp_path, "reverse")
    summary = run(PositivesConfig(dataset.root, vocabulary_size=8, max_positives=P, progress=False, logs=frozenset(part)))
    assert summary.jobs.count("done") == 1  # another vocabulary: the shard is redone, not skipped
    assert summary.flagged == summary.scenes == STATIONARY_SCENES and summary.min_kept == 0
    assert summary.share_fewer_than_max == 1.0 and f"{STATIONARY_SCENES} flagged" in summary.render()
    sets = _read(dataset, "positive_sets", part)
    assert all(r["no_feasible"] and r["fewer_than_max"] and r["kept"] == 0 and r["cover_radius_m"] is None for r in sets)
    assert all(r["rejected_progress"] == 8 for r in sets)  # from rest, reversing makes no progress
    loaded = load_positives(dataset, part[stationary], stationary)
    assert len(loaded) == STATIONARY_SCENES and set(loaded) <= cached
    assert all(len(p) == 0 and p.poses.shape == (0, 8, 3) and p.expert.shape == (8, 3) for p in loaded.values())


def test_rerun_same_bytes_and_resume(computed, tmp_path):
    from clear_data.positives import load_positives
    from pipelines.positives import PositivesConfig, run

    dataset, logs, cached, _ = computed
    log = list(logs)[0]
    part = {"split": logs[log]}
    tables = ("positives", "positive_sets")
    first = {t: dataset.shard_path(t, log, part).read_bytes() for t in tables}
    copy = _copy(dataset, tmp_path, "again")
    config = PositivesConfig(copy.root, max_positives=P, progress=False, logs=frozenset(logs))
    assert run(config).jobs.count("skipped") == 2  # complete: nothing recomputed
    (copy.root / "_markers" / STAGE / f"{log}.json").unlink()  # as if killed before the marker
    copy.shard_path("positives", log, part).unlink()
    with pytest.raises(NoDataError, match="no complete positives"):
        load_positives(copy, part["split"], log)
    summary = run(config)
    assert summary.jobs.count("done") == 1 and summary.jobs.count("skipped") == 1
    assert summary.scenes_computed == MOVING_SCENES and summary.scenes == CACHED_SCENES
    for t in tables:
        assert copy.shard_path(t, log, part).read_bytes() == first[t]
    reseeded = run(PositivesConfig(copy.root, max_positives=P, seed=1, progress=False, logs=frozenset([log])))
    assert reseeded.jobs.count("done") == 1 and reseeded.scenes == MOVING_SCENES


def test_log_without_finished_metric_cache_fails_the_shard(computed):
    from clear_data.navsim.stage import log_shards
    from pipelines.positives import PositivesConfig, run

    dataset, logs, *_ = computed
    (other,) = set(log_shards(dataset)) - set(logs)
    summary = run(PositivesConfig(dataset.root, vocabulary_size=8, progress=False, logs=frozenset([other])))
    assert [r.shard for r in summary.failed] == [other]
    assert "metric_cache_v1 shard" in summary.failed[0].error and "clear-data metric-cache --version pdms" in summary.failed[0].error
    assert dataset.marker(STAGE, other) is None  # retried on the next run


def test_missing_inputs_raise_named_errors(computed, tmp_path):
    from clear_data.positives import load_positives
    from pipelines.positives import PositivesConfig, run

    dataset, logs, *_ = computed
    with pytest.raises(NoDataError, match="size 16"):
        run(PositivesConfig(dataset.root, vocabulary_size=16, progress=False))
    with pytest.raises(NoDataError, match="no complete positives"):
        load_positives(dataset, next(iter(logs.values())), "no_such_log")
    with pytest.raises(NoDataError, match="no vocabulary"):
        run(PositivesConfig(tmp_path / "bare", progress=False))
    with pytest.raises(ConfigError, match="max_positives"):
        run(PositivesConfig(dataset.root, max_positives=0, progress=False))


def test_bad_expert_is_a_named_error(computed):
    from clear_data.pdm.cache.table import caches_from_table
    from clear_data.positives import select_positives

    dataset, logs, *_ = computed
    log, split = next(iter(logs.items()))
    cache = caches_from_table(dataset.read_shard("metric_cache_v1", log, {"split": split}))[0]
    with pytest.raises(ShapeError, match="expert"):
        select_positives(cache, _vocabulary(dataset, 8), np.full((8, 3), np.nan), "stop")
    with pytest.raises(ShapeError, match="expert"):
        select_positives(cache, _vocabulary(dataset, 8), np.zeros((7, 3)), "stop")
