"""The pool job: 2,016 candidates over 18 schemes per scene, labels per scene, scores that match a
direct rescoring, byte-identical reruns, loky workers, failing scenes that do
not stop the job, schema validation, SQL and pictures (the pure rules: ``test_pool_rules.py``;
kills, interrupts and the Ray backend: ``test_interrupts.py``; changed inputs: ``test_jobs.py``).

The fixture gives a copy of the synthetic world a metric cache (v1 and v2) for a few scenes of two
logs, a PCA basis, a 64-entry vocabulary and positive sets; most runs use a small grid.
"""

from __future__ import annotations

import numpy as np
import pytest

from clear_data.errors import ConfigError, SceneError, SchemaError, ShapeError
from clear_data.pools import SchemeGrid, k_opt
from clear_data.pools.generator import GeneratorSpec
from tests.conftest import copy_dataset as _copy
from tests.conftest import pools_config as _config
from tests.conftest import pools_files as _files
from tests.conftest import small_grid

SMALL = small_grid()


@pytest.fixture(scope="module")
def base(pools_base):
    """(dataset, cached tokens, one uncached token of a cached log): ``pools_base`` of conftest."""
    return pools_base


@pytest.fixture(scope="module")
def small(pools_small):
    """A clean small-grid run over the cached scenes plus one uncached scene: ``pools_small`` of conftest."""
    return pools_small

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
