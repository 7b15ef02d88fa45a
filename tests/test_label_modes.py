"""The progress modes against their formulas on hand-made cases; official mode against the conformance
sets (set_a, both metrics, EC same-id), gen_gt against the official scorer's own operands."""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from clear_data.labels.progress import gen_gt_progress, normalised_progress
from clear_data.labels.score import score_entries
from clear_data.labels.settings import LabelSettings
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.aggregate import ep_v1, ep_v2
from clear_data.pdm.scoring.evaluate import previous_frame
from clear_data.pdm.versions import EPDMS, PDMS
from clear_data.tables import Dataset
from tests.conftest import assert_same_scores


def caches_of(dataset: Dataset, version) -> dict:
    return {c.scene_token: c for c in caches_from_table(dataset.read(version.cache_table))}


# -- the modes as formulas ---------------------------------------------------------------------
def test_gen_gt_and_pool_formulas_on_hand_made_cases():
    raw = np.array([20.0, 10.0, 30.0, 12.0, 3.0])
    product = np.array([1.0, 1.0, 0.0, 0.5, 0.0])
    # gen_gt: m_i / max(m_i, m_0), m = raw · product; PDM-Closed m_0 = 15
    np.testing.assert_array_equal(gen_gt_progress(raw, product, 15.0), [1.0, 10 / 15, 0.0, 6 / 15, 0.0])
    # official v2 instead divides the *raw* progress and clips: a failing or half-scored entry keeps its progress
    np.testing.assert_array_equal(ep_v2(raw, product, 15.0), [1.0, 10 / 15, 1.0, 12 / 15, 3 / 15])
    # below the 5 m threshold gen_gt gives 1 even to a failing entry (the zeroing branch is not coded in ZTRS)
    np.testing.assert_array_equal(gen_gt_progress(np.array([2.0, 4.0]), np.array([1.0, 0.0]), 3.0), [1.0, 1.0])
    np.testing.assert_array_equal(ep_v1(np.array([2.0, 4.0]), np.array([1.0, 0.0]), 3.0), [1.0, 0.0])
    # pool: over the entries, no PDM-Closed. v1 (WoTE): m_k / max_j m_j; below 5 m 1, or 0 where failing
    np.testing.assert_array_equal(normalised_progress("pool", PDMS, raw, product, 1e9), [1.0, 0.5, 0.0, 0.3, 0.0])
    np.testing.assert_array_equal(normalised_progress("pool", PDMS, np.array([2.0, 4.0]), np.array([1.0, 0.0]), 99.0), [1.0, 0.0])
    # v2 pool: clip(raw / max_j m_j, 0, 1)
    np.testing.assert_array_equal(normalised_progress("pool", EPDMS, raw, product, 0.0), [1.0, 0.5, 1.0, 0.6, 0.15])
    # official: the version's own rule with the reference
    np.testing.assert_array_equal(normalised_progress("official", EPDMS, raw, product, 15.0), ep_v2(raw, product, 15.0))


# -- conformance: official mode is the official evaluation; gen_gt uses the official operands --
@pytest.fixture(scope="module")
def set_a_cached(set_a_dataset, tmp_path_factory):
    from pipelines import metric_cache

    root = tmp_path_factory.mktemp("labels_set_a") / "ds"
    shutil.copytree(set_a_dataset.root, root)
    for version in ("pdms", "epdms"):
        metric_cache.run(metric_cache.MetricCacheConfig(root, version, progress=False))
    return Dataset(root)


def test_official_mode_equals_the_conformance_sets(set_a, set_a_cached):
    candidates = pq.read_table(set_a / "candidates.parquet").to_pandas()
    v1 = pq.read_table(set_a / "expected.parquet").to_pandas().set_index(["scene_token", "candidate_id"])
    v2 = pq.read_table(set_a / "expected_v2.parquet").to_pandas().set_index(["scene_token", "candidate_id"])
    prev = {r["scene_token"]: r["prev_scene_token"] for r in set_a_cached.read("scenes").to_pylist()}
    ours = {"pdms": {}, "epdms": {}, "ec": {}, "gen_gt": {}}
    for metric, version in (("pdms", PDMS), ("epdms", EPDMS)):
        caches = caches_of(set_a_cached, version)
        frames = {}
        for token, group in sorted(candidates.groupby("scene_token"), key=lambda g: caches[g[0]].ego.time_us):
            poses, ids = np.stack([np.stack(p) for p in group["poses"]]), group["candidate_id"].to_numpy()
            labels, scene = score_entries(LabelSettings(metric, ec="same-entry" if metric == "epdms" else "none"),
                                          caches[token], poses)
            ours[metric].update({(token, i): (labels.values, n) for n, i in enumerate(ids)})
            if metric == "epdms":
                frames[token] = (scene.entries, ids)
                if prev.get(token) in frames:  # --ec-pairs same-id: previous candidates aligned by id
                    aligned = previous_frame(frames[prev[token]][0], frames[prev[token]][1], ids)
                    paired, _ = score_entries(LabelSettings(metric), caches[token], poses, previous=aligned,
                                              previous_scene=prev[token])
                    ours["ec"].update({(token, i): paired.values for i in ids})
                gen_gt, _ = score_entries(LabelSettings(metric, "gen_gt"), caches[token], poses)
                ours["gen_gt"].update({(token, i): (gen_gt.values["ep"], n) for n, i in enumerate(ids)})
    keys = list(v1.index)
    for column in ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms"):
        assert_same_scores([ours["pdms"][k][0][column][ours["pdms"][k][1]] for k in keys], v1[column], column)
    for column in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc"):
        assert_same_scores([ours["epdms"][k][0][column][ours["epdms"][k][1]] for k in keys], v2.loc[keys, column], column)
    assert_same_scores([ours["epdms"][k][0]["epdms"][ours["epdms"][k][1]] for k in keys], v2.loc[keys, "epdms_ec_nan"], "epdms")
    paired = [k for k in keys if k in ours["ec"]]
    at = {k: n for k, (_, n) in ours["epdms"].items()}
    assert_same_scores([ours["ec"][k]["ec"][at[k]] for k in paired], v2.loc[paired, "ec"], "ec")
    # gen_gt from the official scorer's own operands: raw progress, unfiltered product, PDM-Closed's masked progress
    o = v2.loc[keys]
    product = o.raw_nc * o.raw_dac * o.raw_ddc * o.raw_tlc
    reference = o.progress_raw_pdm * o.pdmc_nc * o.pdmc_dac * o.pdmc_ddc * o.pdmc_tlc
    expected = [gen_gt_progress(np.array([p]), np.array([m]), r)[0] for p, m, r in zip(o.progress_raw_pred, product, reference)]
    expected = np.where(o.human_filter_applied & (o.human_ep == 0), 1.0, expected)
    assert_same_scores([ours["gen_gt"][k][0][ours["gen_gt"][k][1]] for k in keys], expected, "gen_gt ep")
