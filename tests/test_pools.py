"""The pool job: 2,016 candidates over 18 schemes per scene, labels per scene, scores that match a
direct rescoring, byte-identical reruns, kill-and-resume, the Ray backend, failing scenes that do
not stop the job, schema validation, SQL and pictures (the pure rules: ``test_pool_rules.py``;
interrupts and changed inputs: ``test_jobs.py``).

The fixture gives a copy of the synthetic world a metric cache (v1 and v2) for a few scenes of two
logs, a PCA basis, a 64-entry vocabulary and positive sets; most runs use a small grid.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import ray

from clear_data.errors import ConfigError, SceneError, SchemaError, ShapeError
from clear_data.pools import SchemeGrid, k_opt
from clear_data.pools.generator import GeneratorSpec
from clear_data.tables import Dataset

SMALL = SchemeGrid(alphas=(0.0, 0.5, 1.0), sizes=(4, 8))
CACHED = {0: 3, 1: 2}  # log rank → scenes with a metric cache
TABLES = ("candidates", "schemes", "labels")


def _copy(dataset: Dataset, parent: Path, name: str) -> Dataset:
    shutil.copytree(dataset.root, parent / name)
    return Dataset(parent / name)


@pytest.fixture(scope="module")
def base(world_dataset, tmp_path_factory):
    """(dataset, cached tokens, one uncached token of a cached log)."""
    from clear_data.maps.api import load_map_api
    from clear_data.navsim.stage import log_shards
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.cache.table import caches_to_table
    from clear_data.pdm.versions import EPDMS, PDMS
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.tables import VOCABULARY, vocabulary_table
    from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary
    from pipelines import pca, positives
    from pipelines.metric_cache import cache_inputs

    dataset = _copy(world_dataset, tmp_path_factory.mktemp("pools"), "ds")
    shards = log_shards(dataset)
    splits = {log: split for log, (split, _) in shards.items()}
    logs = sorted(splits)
    cached, spare = [], None
    for rank, count in CACHED.items():
        log = logs[rank]
        tokens = sorted(r["scene_token"] for r in dataset.read_shard("scenes", log, {"split": splits[log]},
                                                                      columns=["scene_token"]).to_pylist())
        spare = spare or tokens[count]
        scenes = log_scene_inputs(dataset, splits[log], log, set(tokens[:count]))
        maps = {s.map_location: load_map_api(dataset, s.map_location) for s in scenes}
        for version in (PDMS, EPDMS):  # a partial cache, committed as the metric-cache job commits its shards
            caches = [version.build_cache(s, maps[s.map_location])[0] for s in scenes]
            writer = dataset.begin(version.cache_table, log)
            writer.write(version.cache_table, caches_to_table(caches, version.cache_table), {"split": splits[log]})
            writer.commit(cache_inputs(dataset, version, log, shards[log][1]))
        cached += tokens[:count]
    pca.run(pca.PcaConfig(dataset.root, n_components=4))
    sample = sample_trajectories(2000, seed=3)
    vocab = build_vocabulary(sample.poses, KMeansConfig(size=64, seed=0, max_iter=10))
    writer = dataset.begin(VOCABULARY.name, "k64")
    writer.write("vocabulary", vocabulary_table(vocab, sample.speed0, ManeuverConfig())[0], {"size": "64"}, "vocabulary")
    writer.commit({"config": "kinematic sample"}, {"size": 64})
    positives.run(positives.PositivesConfig(dataset.root, max_positives=8, progress=False, logs=frozenset(logs[r] for r in CACHED)))
    return dataset, tuple(sorted(cached)), spare


def _in(tokens) -> str:
    return "scene_token IN (" + ", ".join(f"'{t}'" for t in tokens) + ")"


def _config(root, tokens, **kw):
    from pipelines.pools import PoolsConfig

    kw.setdefault("grid", SMALL)
    kw.setdefault("scenes_per_file", 2)
    return PoolsConfig.from_toml(root, scenes=_in(tokens), progress=False, **kw)


def _files(dataset: Dataset) -> dict[str, bytes]:
    """Every committed pools output file (parquet) by relative path, as the markers list them."""
    files = [dataset.root / f.path for m in dataset.markers("pools_drift-pca") for f in m.files]
    return {str(p.relative_to(dataset.root)): p.read_bytes() for p in files}


def _globbed(dataset: Dataset) -> dict[str, bytes]:
    """Every pools file a reader of the table folders finds (``pl.scan_parquet("DATASET/candidates/**")``, …)."""
    folders = [dataset.root / t for t in TABLES] + [dataset.root / "failures" / "stage=pools_drift-pca"]
    return {str(p.relative_to(dataset.root)): p.read_bytes() for folder in folders for p in sorted(folder.rglob("*.parquet"))}


@pytest.fixture(scope="module")
def small(base, tmp_path_factory):
    """A clean small-grid run over the cached scenes plus one uncached scene."""
    from pipelines.pools import run

    dataset, cached, spare = base
    dataset = _copy(dataset, tmp_path_factory.mktemp("small"), "ds")
    summary = run(_config(dataset.root, cached + (spare,)))
    return dataset, cached, spare, summary


def test_small_run_tables_counts_and_failures(small):
    dataset, cached, spare, summary = small
    grid = SMALL
    cand = dataset.read("candidates")  # validates every shard footer against its schema
    assert cand.num_rows == len(cached) * grid.total_candidates
    counts = cand.group_by(["scene_token", "scheme_id"]).aggregate([("candidate_index", "count")]).to_pylist()
    _, sizes = grid.scheme_arrays()
    assert all(r["candidate_index_count"] == sizes[r["scheme_id"]] for r in counts)
    assert dataset.read("schemes").num_rows == len(cached) * grid.num_schemes
    labels = dataset.read("labels")
    assert sorted(labels.column("scene_token").to_pylist()) == list(cached)
    assert set(labels.column("metrics").to_pylist()) == {"pdms"} and cand.column("epdms").null_count == cand.num_rows
    failures = [f for f in dataset.read("failures").to_pylist() if f["stage"] == "pools_drift-pca"]
    assert [(f["scene_token"], f["error_type"]) for f in failures] == [(spare, "SceneError")]
    assert "no metric_cache_v1 row" in failures[0]["error"]
    assert summary.exit_code == 1 and summary.failed_scenes == 1 and not summary.jobs.failed
    assert len(list((dataset.root / "candidates").rglob("*__part*.parquet"))) == 3  # 3 + 2 scenes, 2 per part


def test_scores_match_a_direct_rescoring_and_labels_are_consistent(small):
    from clear_data.pdm.cache.table import caches_from_table
    from clear_data.pdm.scoring.evaluate import score_candidates
    from clear_data.pdm.versions import PDMS
    from clear_data.tables.codecs import list_array_to_numpy

    dataset, cached, _, _ = small
    token = cached[0]
    import pyarrow.compute as pc

    cand = dataset.read("candidates")
    cand = cand.filter(pc.equal(cand.column("scene_token"), token))
    caches = caches_from_table(dataset.read("metric_cache_v1"))
    cache = next(c for c in caches if c.scene_token == token)
    poses = list_array_to_numpy(cand.column("poses"), (8, 3), "poses")
    direct = score_candidates(PDMS, cache, poses)
    for name in ("nc", "dac", "ep", "ttc", "comfort"):
        np.testing.assert_array_equal(cand.column(f"pdms_{name}").to_numpy(), direct[name])
    np.testing.assert_array_equal(cand.column("pdms").to_numpy(), direct["pdms"])
    scene = dataset.read("scenes", columns=["scene_token", "future_poses"]).to_pylist()
    expert = np.array(next(s["future_poses"] for s in scene if s["scene_token"] == token))
    label = next(r for r in dataset.read("labels").to_pylist() if r["scene_token"] == token)
    assert label["expert_pdms"] == score_candidates(PDMS, cache, expert[None])["pdms"][0]
    best = [max(direct["pdms"][cand.column("scheme_id").to_numpy() == k]) for k in range(SMALL.num_schemes)]
    assert label["pdms_scheme_values"] == best == label["scheme_values"]
    assert label["k_opt"] == int(k_opt(np.array(best), SMALL.scheme_arrays()[1]))
    assert label["pdms_best"] == max(best) and label["k_opt_value"] == best[label["k_opt"]]


def test_rerun_skips_and_second_run_gives_identical_bytes(small, base, tmp_path):
    from pipelines.pools import run

    dataset, cached, spare, _ = small
    again = run(_config(dataset.root, cached + (spare,)))
    assert again.jobs.count("skipped") == 2 and again.scenes == 0
    fresh = _copy(base[0], tmp_path, "fresh")
    run(_config(fresh.root, cached + (spare,)))
    assert _files(fresh) == _files(dataset)
    changed = run(_config(fresh.root, cached + (spare,), seed=1))  # another configuration redoes every log
    assert changed.jobs.count("done") == 2 and _files(fresh) != _files(dataset)


_CHILD = """
import json, os, signal, sys
from clear_data.pools.schemes import SchemeGrid
from clear_data.tables import dataset as tables
from pipelines.pools import PoolsConfig, run
a = json.loads(sys.argv[1])
write, write_json = tables.ShardWriter.write, tables.write_json

def staged(self, table, data, partition=None, name=None):  # SIGKILL once the first part file is staged
    record = write(self, table, data, partition, name)
    if a["at"] == "staged" and table == "labels":
        os.kill(os.getpid(), signal.SIGKILL)
    return record

def marker(path, value):  # SIGKILL after the second log's files are moved into place, before its marker
    if a["at"] == "moved" and "_markers" in str(path) and value["shard"] == a["second"]:
        os.kill(os.getpid(), signal.SIGKILL)
    write_json(path, value)

tables.ShardWriter.write, tables.write_json = staged, marker
run(PoolsConfig.from_toml(a["root"], scenes=a["scenes"], progress=False, scenes_per_file=2,
                          grid=SchemeGrid(tuple(a["alphas"]), tuple(a["sizes"]))))
"""


@pytest.mark.parametrize("at", ["staged", "moved"])
def test_killed_job_shows_nothing_partial_and_resumes_to_identical_bytes(small, base, tmp_path, at):
    """SIGKILL (no cleanup at all) at a fixed point: once the first part file is staged, or between moving the
    second log's files into place and writing its marker. A glob of the table folders sees no partial shard (only a
    complete, unmarked one in the second case, which the dataset's readers ignore); a rerun completes the job."""
    import signal

    from clear_data.pools import pools_stage
    from pipelines.pools import run

    POOLS = pools_stage("drift-pca")

    dataset, cached, spare, _ = small
    first, second = sorted(m.shard for m in dataset.markers(POOLS.name))
    killed = _copy(base[0], tmp_path, "killed")
    args = json.dumps({"root": str(killed.root), "scenes": _in(cached + (spare,)), "alphas": SMALL.alphas, "sizes": SMALL.sizes,
                       "at": at, "second": second})
    proc = subprocess.run([sys.executable, "-c", _CHILD, args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    staging = killed.root / "_staging" / POOLS.name
    if at == "staged":
        assert not killed.markers(POOLS.name) and not _globbed(killed) and not killed.has_table("labels")
        assert [p.name for p in staging.iterdir()] == [first]
    else:
        assert [m.shard for m in killed.markers(POOLS.name)] == [first]
        assert set(_globbed(killed)) - set(_files(killed)) == {p for p in _files(dataset) if second in p}  # whole
        assert {str(p.relative_to(killed.root)) for t in TABLES for p in killed.files(t)} == {
            p for p in _files(killed) if "failures" not in p}
    assert killed.incomplete().get(POOLS.name) == [first if at == "staged" else second]  # `info` lists the shard
    summary = run(_config(killed.root, cached + (spare,)))
    assert summary.jobs.count("done") == (2 if at == "staged" else 1) and not list(staging.rglob("*.parquet"))
    assert _globbed(killed) == _files(killed) == _files(dataset)


@pytest.fixture(scope="module")
def ray_session():
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_ray_backend_gives_identical_bytes(small, base, tmp_path, ray_session):
    from pipelines.pools import run

    dataset, cached, spare, _ = small
    other = _copy(base[0], tmp_path, "ray")
    summary = run(_config(other.root, cached + (spare,), backend="ray", workers=2))
    assert summary.jobs.count("done") == 2
    assert _files(other) == _files(dataset) == _globbed(other)


def test_a_signal_stops_the_ray_backend_and_a_rerun_continues(small, base, tmp_path, ray_session, monkeypatch):
    """SIGINT to the driver as Ray reports the first finished log: the rest is cancelled, the finished log kept
    and skipped by the rerun."""
    import signal

    from clear_data.errors import JobInterrupted
    from pipelines.pools import run

    dataset, cached, spare, _ = small
    other = _copy(base[0], tmp_path, "ray_stopped")
    wait = ray.wait

    def reported(refs, **kwargs):
        done, rest = wait(refs, **kwargs)
        if done:
            signal.raise_signal(signal.SIGINT)
        return done, rest

    monkeypatch.setattr(ray, "wait", reported)
    with pytest.raises(JobInterrupted) as stopped:
        run(_config(other.root, cached + (spare,), backend="ray", workers=2))
    monkeypatch.undo()
    assert stopped.value.exit_code == 130 and stopped.value.summary.pending
    committed = [m.shard for m in other.markers("pools_drift-pca")]
    assert 1 <= len(committed) < 2 and set(_globbed(other)) == set(_files(other))
    summary = run(_config(other.root, cached + (spare,)))
    assert summary.jobs.count("skipped") == len(committed) and summary.jobs.count("done") == 2 - len(committed)
    assert _files(other) == _files(dataset) == _globbed(other)


def test_loky_workers_give_identical_bytes(small, base, tmp_path):
    from pipelines.pools import run

    dataset, cached, spare, _ = small
    other = _copy(base[0], tmp_path, "loky")
    run(_config(other.root, cached + (spare,), workers=2))
    assert _files(other) == _files(dataset)


def test_failing_scene_is_recorded_and_the_job_goes_on(base, tmp_path):
    from clear_data.pools import drift_pca
    from pipelines.pools import GENERATORS, run

    dataset, cached, _ = base
    dataset = _copy(dataset, tmp_path, "failing")
    victim = cached[1]

    class Fragile:
        name = "fragile-test"

        def __init__(self, inner):
            self.inner = inner

        def describe(self):
            return {"generator": self.name, "inner": self.inner.describe()}

        def generate(self, scene, alpha, n, seed):
            if scene.scene_token == victim:
                raise SceneError(scene.scene_token, "generator exploded on purpose")
            return self.inner.generate(scene, alpha, n, seed)

    spec = GeneratorSpec("fragile-test", lambda ds, params: Fragile(drift_pca.SPEC.build(ds, params)),
                         drift_pca.SPEC.read_scenes, drift_pca.SPEC.upstream)
    summary = run(_config(dataset.root, cached, generator="fragile-test"), {**GENERATORS, spec.name: spec})
    assert summary.exit_code == 1 and summary.failed_scenes == 1 and summary.scenes == len(cached) - 1
    rows = [r for r in dataset.read("failures").to_pylist() if r["stage"] == "pools_fragile-test"]
    assert [(r["scene_token"], r["error_type"]) for r in rows] == [(victim, "SceneError")]
    assert "exploded on purpose" in rows[0]["error"]
    assert sorted(dataset.read("labels").column("scene_token").to_pylist()) == sorted(set(cached) - {victim})


def test_a_bug_is_not_swallowed(base, tmp_path):
    from clear_data.pools import drift_pca
    from pipelines.pools import GENERATORS, run

    dataset, cached, _ = base

    class Buggy:
        name = "buggy-test"

        def describe(self):
            return {"generator": self.name}

        def generate(self, scene, alpha, n, seed):
            raise ZeroDivisionError("a bug, not a named error")

    spec = GeneratorSpec("buggy-test", lambda ds, params: Buggy(), drift_pca.SPEC.read_scenes, drift_pca.SPEC.upstream)
    with pytest.raises(ZeroDivisionError):
        run(_config(_copy(dataset, tmp_path, "buggy").root, cached[:1], generator="buggy-test"), {**GENERATORS, spec.name: spec})
    with pytest.raises(ConfigError, match="unknown generator"):
        run(_config(dataset.root, cached[:1], generator="no-such-generator"))


def test_bad_scene_filter_and_malformed_tables_raise_named_errors(small):
    from pipelines.pools import PoolsConfig, run

    dataset, cached, _, _ = small
    with pytest.raises(ConfigError, match="WHERE clause"):
        run(PoolsConfig.from_toml(dataset.root, scenes="no_such_column = 1", progress=False))
    labels = dataset.read_shard("labels", f"{dataset.read('labels').column('log_name')[0]}__part00000",
                                {"generator": "drift-pca", "split": "synthetic"})
    writer = dataset.begin("pools_drift-pca", "bad")
    with pytest.raises(SchemaError, match="missing"):
        writer.write("labels", labels.drop_columns(["k_opt"]), {"generator": "drift-pca", "split": "synthetic"})
    cand = dataset.read("candidates").slice(0, 4).drop_columns(["generator", "split"])
    import pyarrow as pa

    from clear_data.tables.codecs import nested

    short = cand.set_column(cand.schema.get_field_index("poses"), "poses", nested(np.zeros((4, 7, 3)), pa.float64()))
    with pytest.raises(ShapeError, match="expected length 8"):
        writer.write("candidates", short, {"generator": "drift-pca", "split": "synthetic"})


def test_real_grid_sql_examples_and_figures(base, tmp_path):
    from clear_data.pools.report import draw_figures
    from clear_data.tables.sql import query
    from pipelines.pools import EXAMPLE_SQL, run

    dataset, cached, _ = base
    dataset = _copy(dataset, tmp_path, "full")
    two = cached[:1] + cached[-1:]  # one scene of each log
    summary = run(_config(dataset.root, two, grid=SchemeGrid(), scenes_per_file=16))
    assert summary.exit_code == 0 and summary.candidates == 2 * 2016
    per_scene = query(dataset, "SELECT scene_token, count(*) AS c, count(DISTINCT scheme_id) AS s FROM candidates GROUP BY 1").to_pylist()
    assert sorted(r["scene_token"] for r in per_scene) == sorted(two) and all(r["c"] == 2016 and r["s"] == 18 for r in per_scene)
    assert query(dataset, "SELECT count(*) AS c FROM labels").to_pylist() == [{"c": 2}]
    for name, sql in EXAMPLE_SQL.items():
        assert query(dataset, sql).num_rows > 0 or name == "expert_beats_all", name
    geometry = query(dataset, "SELECT alpha, avg(diversity_m) AS d, avg(expert_distance_m) AS e FROM schemes GROUP BY 1 ORDER BY 1").to_pydict()
    assert geometry["d"][0] > 2 * geometry["d"][-1] and geometry["e"][0] > 2 * geometry["e"][-1]
    paths = draw_figures(dataset, tmp_path / "figures", "drift-pca", scenes=2)
    assert len(paths) == 5 and all(p.stat().st_size > 10_000 and p.read_bytes()[:4] == b"\x89PNG" for p in paths)
    assert {p.name for p in paths} >= {"pools_summary.png", "pools_scores.png", "pools_k_opt.png"}


def test_both_metrics_keep_pdms_and_add_epdms(small, base, tmp_path):
    from pipelines.pools import run

    dataset, cached, _, _ = small
    both = _copy(base[0], tmp_path, "both")
    summary = run(_config(both.root, cached, metric="both"))
    assert summary.exit_code == 0
    one, two = dataset.read("candidates"), both.read("candidates")
    for name in ("pdms", "pdms_nc", "pdms_ep", "poses", "seed"):
        assert one.column(name).equals(two.column(name)), name
    assert two.column("epdms").null_count == 0 and set(two.column("metrics").to_pylist()) == {"pdms,epdms"}
    assert np.isnan(two.column("epdms_ec").to_numpy()).all()  # no same-candidate pairing across scenes in pools
    labels = both.read("labels")
    assert labels.column("epdms_k_opt").null_count == 0 and labels.column("expert_epdms").null_count == 0
    assert set(labels.column("label_metric").to_pylist()) == {"pdms"}


def test_epdms_alone_matches_the_both_run(small, base, tmp_path):
    from pipelines.pools import run

    dataset, cached, _, _ = small
    only = _copy(base[0], tmp_path, "epdms")
    both = _copy(base[0], tmp_path, "both2")
    run(_config(only.root, cached[:1], metric="epdms"))
    run(_config(both.root, cached[:1], metric="both"))
    a, b = only.read("candidates"), both.read("candidates")
    assert a.column("pdms").null_count == a.num_rows and a.column("epdms").equals(b.column("epdms"))
    labels = only.read("labels").to_pylist()[0]
    assert labels["label_metric"] == "epdms" and labels["pdms_k_opt"] is None and labels["k_opt"] == labels["epdms_k_opt"]
    assert only.read("schemes").column("pdms_max").null_count == SMALL.num_schemes


def test_scene_without_positives_pools_the_jittered_expert(base, tmp_path, monkeypatch):
    import clear_data.pools.drift_pca as drift_pca
    import pipelines.pools as pools
    from clear_data.positives import ScenePositives

    dataset, cached, _ = base
    dataset = _copy(dataset, tmp_path, "bare")
    bare = cached[0]
    real = drift_pca.load_positives

    def without_one(ds, split, log):
        out = real(ds, split, log)
        if bare in out:
            p = out[bare]
            out[bare] = ScenePositives(bare, np.zeros((0, 8, 3)), p.expert, np.zeros(0, np.int64), np.zeros(0, object))
        return out

    monkeypatch.setattr(drift_pca, "load_positives", without_one)
    summary = pools.run(_config(dataset.root, cached[:2]))
    assert summary.exit_code == 0
    cand = dataset.read("candidates").to_pydict()
    anchors = np.array(cand["anchor"])[np.array(cand["scene_token"]) == bare]
    assert len(anchors) == SMALL.total_candidates and (anchors == -1).all()
    labels = {r["scene_token"]: r for r in dataset.read("labels").to_pylist()}
    assert labels[bare]["num_positives"] == 0 and labels[cached[1]]["num_positives"] > 0
    schemes = [r for r in dataset.read("schemes").to_pylist() if r["scene_token"] == bare]
    assert all(r["anchors_used"] == 0 for r in schemes)
    by_alpha = {r["alpha"]: r["expert_distance_m"] for r in schemes if r["n"] == 8}
    assert by_alpha[0.0] > by_alpha[1.0]  # the jitter shrinks as α → 1
