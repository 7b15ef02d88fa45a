"""score-vocabulary rows against the scorer and the mode formulas, EC options, resumable shards; every
export loaded by a loader written to its consumer's documented expectations and checked row by row
against our tables. Hand-made mode cases and the conformance sets: ``test_label_modes.py``."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pyarrow.dataset as ds
import pytest

from clear_data.labels.progress import gen_gt_progress
from clear_data.labels.settings import LabelSettings
from clear_data.labels.table import STAGE, TABLE
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.evaluate import score_candidates, with_extended_comfort
from clear_data.pdm.scoring.metrics.extended_comfort import extended_comfort
from clear_data.pdm.versions import EPDMS
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.trajectory.tables import read_vocabulary
from pipelines.cli import main as cli
from pipelines.score_vocabulary import ScoreVocabularyConfig, run

K = 16  # pipeline_dataset's vocabulary
RUNS = {"gtrs": dict(metric="epdms", progress_mode="gen_gt"),
        "ztrs": dict(metric="epdms", progress_mode="gen_gt", rule="ztrs"),
        "wote": dict(metric="pdms", progress_mode="pool"),
        "wote10": dict(metric="pdms", progress_mode="pool", rule="wote"),
        "same": dict(metric="epdms", ec="same-entry"),
        "expert": dict(metric="epdms", ec="expert", human_filter=False)}


def setting(name: str) -> str:
    kw = RUNS[name]
    return LabelSettings(kw["metric"], kw.get("progress_mode", "official"), kw.get("human_filter", True), kw.get("ec", "none"),
                         kw.get("rule", "navsim")).name(K)


@pytest.fixture(scope="module")
def labelled(pipeline_dataset, tmp_path_factory):
    """A copy of ``pipeline_dataset`` labelled in the six settings (EC ones on the first log only)."""
    root = tmp_path_factory.mktemp("labels") / "ds"
    shutil.copytree(pipeline_dataset.root, root)
    first = sorted(m.shard for m in Dataset(root).markers("ingest") if "map_location" in m.extra)[0]
    for name, kw in RUNS.items():
        logs = frozenset([first]) if kw.get("ec") else None
        summary = run(ScoreVocabularyConfig(root, progress=False, logs=logs, **kw))
        assert summary.exit_code == 0, summary.render()
    return Dataset(root)


def rows(dataset: Dataset, name: str) -> dict[str, dict]:
    """token → the row of setting ``name``, list columns as (K,) arrays."""
    table = dataset.read(TABLE, filter=ds.field("setting") == setting(name))
    out = {}
    lists = {c: list_array_to_numpy(table.column(c), (K,), c) for c in table.column_names
             if str(table.schema.field(c).type).startswith("list<item: double") and table.column(c).null_count == 0}
    for i, row in enumerate(table.drop_columns(list(lists)).to_pylist()):
        out[row["scene_token"]] = {**row, **{c: v[i] for c, v in lists.items()}}
    return out


def caches_of(dataset: Dataset, version) -> dict:
    return {c.scene_token: c for c in caches_from_table(dataset.read(version.cache_table))}


# -- rows of the job --------------------------------------------------------------------------
def test_every_row_records_its_setting(labelled):
    digest = labelled.marker("vocabulary", f"k{K}").digest
    for name, kw in RUNS.items():
        got = rows(labelled, name)
        assert got, name
        for row in got.values():
            assert row["metric"] == kw["metric"] and row["progress_mode"] == kw.get("progress_mode", "official")
            assert row["human_filter"] == (kw.get("human_filter", True) and kw["metric"] == "epdms")
            assert row["ec_mode"] == kw.get("ec", "none") and row["vocabulary_size"] == K and row["vocabulary"] == digest
            assert row["rule"] == kw.get("rule", "navsim") and row["scored_hz"] == 2
            assert all(len(row[c]) == K for c in ("nc", "dac", "ep", "score", "goal_dac", "progress_m"))
            assert (row["comfort"] is None) == (kw["metric"] == "epdms") and (row["lk"] is None) == (kw["metric"] == "pdms")
    scenes = labelled.read("scenes").num_rows
    assert len(rows(labelled, "gtrs")) == len(rows(labelled, "wote")) == scenes


def test_official_rows_equal_the_scorer_and_same_entry_ec(labelled):
    """Official mode is ``score_candidates`` itself; same-entry EC pairs entry k with entry k of the preceding scene."""
    got = rows(labelled, "same")
    caches, poses = caches_of(labelled, EPDMS), read_vocabulary(labelled, K).poses
    scored = {t: score_candidates(EPDMS, caches[t], poses) for t in got}
    paired = 0
    for token, row in got.items():
        scores = scored[token]
        previous = row["ec_previous_scene"]
        if previous is not None:
            scores = with_extended_comfort(EPDMS, scores, scored[previous])
            paired += 1
        for column in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec"):
            np.testing.assert_array_equal(row[column], scores.values[column], err_msg=column)
        np.testing.assert_array_equal(row["score"], scores.values["epdms"])
        np.testing.assert_array_equal(row["progress_m"], scores.progress_m)
    assert paired == len(got) - 1  # every scene but the log's first has its preceding scene


def test_gen_gt_rows_follow_the_formula(labelled):
    gen_gt, official = rows(labelled, "gtrs"), rows(labelled, "same")
    checked = 0
    for token, row in gen_gt.items():
        product = row["nc"] * row["dac"] * row["ddc"] * row["tlc"]
        expected = product * (5 * row["ep"] + 5 * row["ttc"] + 2 * row["lk"] + 2 * row["hc"]) / 14  # EC NaN: over 14
        np.testing.assert_allclose(row["score"], expected, rtol=0, atol=1e-12)
        if set(row["human_failed"]) & {"nc", "dac", "ddc", "tlc", "ep"}:
            continue  # the filter reset a metric EP saw before it (or EP itself): the stored product is not EP's
        np.testing.assert_array_equal(row["ep"], gen_gt_progress(row["progress_m"], product, row["reference_progress_m"]))
        if token in official:  # where every multiplicative metric is 1 the two modes agree
            ones = product == 1.0
            np.testing.assert_array_equal(row["ep"][ones], official[token]["ep"][ones])
            checked += int(ones.sum())
    assert checked > 0


def test_ztrs_rule_keeps_the_score_from_before_the_filter(labelled):
    """Every sub-score as the navsim rule; pdm_score the unfiltered aggregate, or ones where the human fails a product term."""
    ztrs, navsim = rows(labelled, "ztrs"), rows(labelled, "gtrs")
    assert ztrs.keys() == navsim.keys()
    for token, row in ztrs.items():
        for column in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "progress_m", "goal_dac"):
            np.testing.assert_array_equal(row[column], navsim[token][column], err_msg=column)
        if not row["human_failed"]:
            np.testing.assert_array_equal(row["score"], navsim[token]["score"])


def test_wote_rule_multiplies_ddc_in(labelled):
    for row in rows(labelled, "wote10").values():
        product = row["nc"] * row["dac"] * row["ddc"]
        masked = row["progress_m"] * product
        best = masked.max()
        expected = masked / best if best > 5.0 else np.where(product == 0.0, 0.0, 1.0)
        np.testing.assert_array_equal(row["ep"], expected)
        np.testing.assert_array_equal(row["score"], product * ((5 * row["ep"] + 5 * row["ttc"]) + 2 * row["comfort"]) / 12)


def test_pool_rows_follow_the_formula(labelled):
    for row in rows(labelled, "wote").values():
        product = row["nc"] * row["dac"]
        masked = row["progress_m"] * product
        best = masked.max()
        expected = masked / best if best > 5.0 else np.where(product == 0.0, 0.0, 1.0)
        np.testing.assert_array_equal(row["ep"], expected)
        score = product * (5 * row["ep"] + 5 * row["ttc"] + 2 * row["comfort"]) / 12
        np.testing.assert_allclose(row["score"], score, rtol=0, atol=1e-12)


def test_expert_ec_compares_with_the_preceding_scenes_expert(labelled):
    got = rows(labelled, "expert")
    caches, poses = caches_of(labelled, EPDMS), read_vocabulary(labelled, K).poses
    experts = {r["scene_token"]: np.asarray(r["future_poses"]) for r in labelled.read("scenes").to_pylist()}
    paired = [(t, r) for t, r in got.items() if r["ec_previous_scene"] is not None]
    assert len(paired) == len(got) - 1
    for token, row in paired[:5]:
        previous = row["ec_previous_scene"]
        expert = score_candidates(EPDMS, caches[previous], experts[previous][None], human_filter=False)
        now = score_candidates(EPDMS, caches[token], poses, human_filter=False)
        gap = caches[token].ego.time_us * 1e-6 - caches[previous].ego.time_us * 1e-6
        np.testing.assert_array_equal(row["ec"], extended_comfort(now.states, np.repeat(expert.states, K, axis=0), gap))


def test_rerun_skips_and_a_lost_shard_comes_back_byte_identical(labelled):
    config = ScoreVocabularyConfig(labelled.root, progress=False, **RUNS["wote"])
    assert run(config).jobs.count("skipped") == 3
    marker = sorted((m for m in labelled.markers(STAGE.name) if m.shard.endswith(setting("wote"))), key=lambda m: m.shard)[0]
    before = {f.path: (labelled.root / f.path).read_bytes() for f in marker.files}
    (labelled.root / "_markers" / STAGE.name / f"{marker.shard}.json").unlink()
    summary = run(config)
    assert summary.jobs.count("done") == 1 and summary.jobs.count("skipped") == 2
    assert {p: (labelled.root / p).read_bytes() for p in before} == before


def test_a_scene_without_a_cache_fails_alone(labelled, tmp_path):
    from tests.conftest import commit_metric_cache

    root = tmp_path / "ds"
    shutil.copytree(labelled.root, root)
    dataset = Dataset(root)
    log = sorted(m.shard for m in dataset.markers("ingest") if "map_location" in m.extra)[0]
    split = dataset.marker("ingest", log).extra["split"]
    caches = caches_from_table(dataset.read_shard(EPDMS.cache_table, log, {"split": split}))
    commit_metric_cache(dataset, EPDMS, log, caches[2:])  # two scenes lose their row; their dependents are retracted
    summary = run(ScoreVocabularyConfig(root, progress=False, logs=frozenset([log]), **RUNS["gtrs"]))
    assert summary.exit_code == 1 and summary.scenes == len(caches) - 2 and summary.failed_scenes == 2
    failures = dataset.read("failures", filter=ds.field("stage") == STAGE.name).to_pylist()
    assert sorted(f["scene_token"] for f in failures) == sorted(c.scene_token for c in caches[:2])
    assert all(f"no {EPDMS.cache_table} row" in f["error"] for f in failures)
    assert "2 scenes failed" in summary.render()


def test_refused_settings_are_one_line(labelled, capsys):
    for argv in (["score-vocabulary", "--dataset", str(labelled.root), "--metric", "pdms", "--ec", "same-entry"],
                 ["score-vocabulary", "--dataset", str(labelled.root), "--metric", "pdms", "--human-filter", "off"],
                 ["score-vocabulary", "--dataset", str(labelled.root), "--vocabulary-size", "99"]):
        assert cli(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("clear-data score-vocabulary: error: "), err


def test_vocabulary_scores_stream_whole(labelled):
    from clear_models.data import ParquetStream

    stream = ParquetStream.from_table(labelled, TABLE, shuffle=False)
    got = list(stream)
    assert len(got) == labelled.read(TABLE).num_rows and all(len(r["score"]) == K for r in got)


# -- exports, read as their consumers read them -----------------------------------------------
GTRS_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance",
             "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort", "pdm_score")
OURS = dict(zip(GTRS_KEYS, ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "score")))
WOTE_SIM_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound", "comfort")


def gtrs_load(pkl, tokens, k):
    """GTRS/ZTRS agent: ``pickle.load`` the dict; per key, stack ``[token][key][None]`` over the batch (ZTRS adds
    pdm_score); NC and DDC 0.5 → 0 (three_to_two_classes)."""
    with open(pkl, "rb") as f:
        full = pickle.load(f)
    scores = {key: np.concatenate([full[t][key][None] for t in tokens], axis=0) for key in GTRS_KEYS}
    for key, value in scores.items():
        assert value.dtype == np.float16 and value.shape == (len(tokens), k), key
    assert all(set(full[t]) == set(GTRS_KEYS) for t in full)
    for key in ("no_at_fault_collisions", "driving_direction_compliance"):
        scores[key] = np.where(scores[key] == 0.5, 0.0, scores[key]).astype(np.float16)
    return full, scores


def wote_load(path):
    """WoTE target builder: ``np.load(..., allow_pickle=True).item()``, ``[token]['trajectory_scores'][0]``, 5 keys vstacked."""
    full = np.load(path, allow_pickle=True).item()
    sim = {}
    for token, value in full.items():
        assert value["valid"] is True and len(value["trajectory_scores"]) == 1
        single = value["trajectory_scores"][0]
        assert all(v.dtype == np.float64 and v.ndim == 1 for v in single.values()) and len(single) == 7
        sim[token] = np.vstack([single[key] for key in WOTE_SIM_KEYS]).astype(np.float32)  # (5, K)
    return sim


def goalflow_load(folder, token):
    """GoalFlow dataset: ``{token}.gz.npz`` opened with np.load, first member cast to float32."""
    with open(folder / f"{token}.gz.npz", "rb") as f:
        data = np.load(f, allow_pickle=True)
        return list(data.values())[0].astype(np.float32)


@pytest.fixture(scope="module")
def exported(labelled, tmp_path_factory):
    from pipelines.export import ExportConfig
    from pipelines.export import run as export

    out = tmp_path_factory.mktemp("exports")
    configs = {"gtrs": ExportConfig(labelled.root, "gtrs", out / "gtrs", progress=False),
               "gtrs3": ExportConfig(labelled.root, "gtrs", out / "gtrs3", shards=3, progress=False),
               "wote": ExportConfig(labelled.root, "wote", out / "wote", progress=False),
               "goalflow": ExportConfig(labelled.root, "goalflow", out / "goalflow", setting=setting("gtrs"), progress=False)}
    configs.update({f"pools_{f}": ExportConfig(labelled.root, f, out / f"pools_{f}", source="pools", progress=False)
                    for f in ("gtrs", "wote", "goalflow")})
    return {name: export(config) for name, config in configs.items()}


GTRS_LABELS, GTRS_VOCAB = "traj_pdm_v2/ori/navtrain_{k}{sub}.pkl", "traj_final/{k}.npy"  # ZTRS / GTRS config paths
WOTE_DIR = "dataset/extra_data/planning_vb"


def test_gtrs_export_is_what_the_gtrs_agent_loads(labelled, exported):
    result, ours = exported["gtrs"], rows(labelled, "ztrs")
    assert result.source.describe["setting"] == setting("ztrs")  # the gen_gt, filter-on, no-EC, ZTRS-rule setting
    path = result.result.out / GTRS_LABELS.format(k=K, sub="")
    data = path.read_bytes()
    assert b"numpy._core" not in data and b"numpy.core.multiarray" in data  # loadable by a NAVSIM env's NumPy 1.x
    tokens = sorted(ours)
    full, batch = gtrs_load(path, tokens, K)
    assert sorted(full) == tokens
    for token in tokens:
        for key, name in OURS.items():
            np.testing.assert_array_equal(full[token][key], ours[token][name].astype(np.float16), err_msg=key)
    vocab = np.load(result.result.out / GTRS_VOCAB.format(k=K))
    assert vocab.dtype == np.float32 and vocab.shape == (K, 40, 3)
    sampled = vocab[:, [5 * k - 1 for k in range(1, 9)]]  # gtrs_agent: rows 4, 9, …, 39
    np.testing.assert_array_equal(sampled, read_vocabulary(labelled, K).poses.astype(np.float32))
    # --shards 3: contiguous parts whose dict union (merge_subsets.py) is the whole
    merged = {}
    for i in (1, 2, 3):
        with open(exported["gtrs3"].result.out / GTRS_LABELS.format(k=K, sub=f"_sub{i}"), "rb") as f:
            part = pickle.load(f)
        assert abs(len(part) - len(tokens) / 3) < 1
        merged.update(part)
    assert list(merged) == list(full) and all(np.array_equal(merged[t][k], full[t][k]) for t in full for k in GTRS_KEYS)


def test_wote_export_is_what_the_wote_target_builder_loads(labelled, exported):
    out, ours = exported["wote"].result.out / WOTE_DIR, rows(labelled, "wote10")
    assert exported["wote"].source.describe["setting"] == setting("wote10")
    sim = wote_load(out / f"formatted_pdm_score_{K}.npy")
    assert sorted(sim) == sorted(ours)
    full = np.load(out / f"formatted_pdm_score_{K}.npy", allow_pickle=True).item()
    for token, row in ours.items():
        np.testing.assert_array_equal(sim[token], np.vstack([row[c] for c in ("nc", "dac", "ep", "ttc", "comfort")]).astype(np.float32))
        single = full[token]["trajectory_scores"][0]
        np.testing.assert_array_equal(single["driving_direction_compliance"], row["ddc"])
        np.testing.assert_array_equal(single["score"], row["score"])
    anchors = np.load(out / f"trajectory_anchors_{K}.npy")
    assert anchors.dtype == np.float32 and anchors.shape == (K, 8, 3)
    np.testing.assert_array_equal(anchors, read_vocabulary(labelled, K).poses.astype(np.float32))


def test_goalflow_export_is_what_the_goalflow_dataset_loads(labelled, exported):
    out, ours = exported["goalflow"].result.out, rows(labelled, "gtrs")
    for token, row in ours.items():
        label = goalflow_load(out / "dac_label", token)
        assert label.shape == (K,) and set(np.unique(label)) <= {0.0, 1.0}
        np.testing.assert_array_equal(label, row["goal_dac"].astype(np.float32))
    goals = np.load(out / "data" / f"cluster_points_{K}_.npy")
    np.testing.assert_array_equal(goals, read_vocabulary(labelled, K).poses[:, -1])


def test_pool_exports_match_the_candidates_table(labelled, exported):
    table = labelled.read("candidates").to_pandas().sort_values(["scene_token", "scheme_id", "candidate_index"])
    pools = {t: g for t, g in table.groupby("scene_token")}
    m = len(next(iter(pools.values())))
    out = {f: exported[f"pools_{f}"].result.out for f in ("gtrs", "wote", "goalflow")}
    full, _ = gtrs_load(out["gtrs"] / GTRS_LABELS.format(k=m, sub=""), sorted(pools), m)
    sim = wote_load(out["wote"] / WOTE_DIR / f"formatted_pdm_score_{m}.npy")
    with open(out["gtrs"] / "traj_pdm_v2" / "ori" / f"trajectories_{m}.pkl", "rb") as f:
        trajectories = pickle.load(f)
    for token, pool in pools.items():
        for key, name in OURS.items():
            column = "epdms" if name == "score" else f"epdms_{name}"
            np.testing.assert_array_equal(full[token][key], pool[column].to_numpy().astype(np.float16), err_msg=key)
        wote = np.vstack([pool[f"pdms_{c}"].to_numpy() for c in ("nc", "dac", "ep", "ttc", "comfort")]).astype(np.float32)
        np.testing.assert_array_equal(sim[token], wote)
        np.testing.assert_array_equal(goalflow_load(out["goalflow"] / "dac_label", token),
                                      pool["pdms_dac"].to_numpy().astype(np.float32))
        poses = np.stack([np.stack(p) for p in pool["poses"]]).astype(np.float32)
        assert trajectories[token].dtype == np.float32 and np.array_equal(trajectories[token], poses)


def test_exports_rewrite_the_same_bytes_and_refuse_in_one_line(labelled, exported, tmp_path, capsys):
    from pipelines.export import ExportConfig
    from pipelines.export import run as export

    again = export(ExportConfig(labelled.root, "gtrs", tmp_path / "again", progress=False))
    first = exported["gtrs"].result.out
    assert all((first / f).read_bytes() == (again.result.out / f).read_bytes() for f in again.result.files)
    d = str(labelled.root)
    for argv in (["export", "--dataset", d, "--format", "gtrs", "--out", str(tmp_path / "x"), "--setting", setting("wote")],
                 ["export", "--dataset", d, "--format", "goalflow", "--out", str(tmp_path / "x")],
                 ["export", "--dataset", d, "--format", "goalflow", "--out", str(tmp_path / "x"), "--shards", "2",
                  "--setting", setting("gtrs")]):
        assert cli(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("clear-data export: error: "), err
