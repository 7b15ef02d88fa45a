"""The progress modes and label rules against their formulas on hand-made cases; official mode against the
conformance sets (set_a, both metrics, EC same-id), gen_gt against the official scorer's own operands; 10 Hz
entries scored from their own 40 poses (and, where an oracle run left its file, against the official scorer)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from clear_data.errors import ConfigError, ShapeError
from clear_data.labels.progress import gen_gt_progress, normalised_progress
from clear_data.labels.rules import apply_rule, ddc_v1_0
from clear_data.labels.score import entry_sampling, score_entries
from clear_data.labels.settings import LabelSettings
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.config import CANDIDATE_SAMPLING, Sampling
from clear_data.pdm.scoring.aggregate import ep_v1, ep_v2
from clear_data.pdm.scoring.evaluate import previous_frame, score_candidates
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


# -- the label rules on hand-made cases --------------------------------------------------------
def _v2_values(**overrides) -> dict:
    """Three entries' unfiltered EPDMS sub-scores (EC absent)."""
    values = {"nc": np.array([1.0, 0.5, 1.0]), "dac": np.array([1.0, 1.0, 0.0]), "ddc": np.array([1.0, 1.0, 1.0]),
              "tlc": np.array([1.0, 1.0, 1.0]), "ep": np.zeros(3), "ttc": np.array([1.0, 0.0, 1.0]),
              "lk": np.array([0.0, 1.0, 1.0]), "hc": np.array([1.0, 1.0, 1.0]), "ec": np.full(3, np.nan)}
    values.update({k: np.asarray(v, dtype=float) for k, v in overrides.items()})
    return values


def test_ztrs_rule_keeps_the_unfiltered_score_and_writes_ones_where_the_human_scores_0():
    raw, reference = np.array([20.0, 10.0, 30.0]), 15.0
    navsim, ztrs = LabelSettings("epdms", "gen_gt"), LabelSettings("epdms", "gen_gt", rule="ztrs")
    # the human fails LK only: LK set to ones; ZTRS keeps pdm_score from before (LK 0 weighs in), NAVSIM recomputes
    a, b = apply_rule(navsim, _v2_values(), raw, reference, ("lk",)), apply_rule(ztrs, _v2_values(), raw, reference, ("lk",))
    np.testing.assert_array_equal(a["lk"], [1.0, 1.0, 1.0]) and np.testing.assert_array_equal(b["lk"], [1.0, 1.0, 1.0])
    ep = [1.0, 5 / 15, 0.0]  # gen_gt: masked / max(masked, 15); entry 3 fails DAC
    np.testing.assert_array_equal(b["ep"], ep)
    np.testing.assert_allclose(a["epdms"], [1.0 * (5 * 1 + 5 * 1 + 2 * 1 + 2 * 1) / 14, 0.5 * (5 * ep[1] + 0 + 2 + 2) / 14, 0.0])
    np.testing.assert_allclose(b["epdms"], [1.0 * (5 * 1 + 5 * 1 + 2 * 0 + 2 * 1) / 14, 0.5 * (5 * ep[1] + 0 + 2 + 2) / 14, 0.0])
    assert a["epdms"][0] != b["epdms"][0]
    # the human fails DAC: its own pdm_score is 0, so ZTRS writes pdm_score = ones(K) (DAC itself set to ones too)
    c = apply_rule(ztrs, _v2_values(), raw, reference, ("dac",))
    np.testing.assert_array_equal(c["epdms"], np.ones(3)) and np.testing.assert_array_equal(c["dac"], np.ones(3))
    np.testing.assert_array_equal(c["ep"], ep)  # EP from the product before the filter (entry 3 still 0)
    # no human failure: both rules agree bit for bit
    for rule in (navsim, ztrs):
        np.testing.assert_array_equal(apply_rule(rule, _v2_values(), raw, reference, ())["epdms"],
                                      apply_rule(navsim, _v2_values(), raw, reference, ())["epdms"])


def test_wote_rule_is_navsim_v1_0_ddc_multiplicative_over_the_pool():
    wote, v11 = LabelSettings("pdms", "pool", rule="wote"), LabelSettings("pdms", "pool")
    values = {"nc": np.array([1.0, 1.0, 1.0, 0.5]), "dac": np.ones(4), "ddc": np.array([1.0, 0.5, 0.0, 1.0]),
              "ep": np.zeros(4), "ttc": np.array([1.0, 1.0, 1.0, 0.0]), "comfort": np.array([1.0, 0.0, 1.0, 1.0])}
    raw = np.array([10.0, 20.0, 40.0, 16.0])
    a, b = apply_rule(wote, values, raw, 99.0, ()), apply_rule(v11, values, raw, 99.0, ())
    # v1.0: M = NC·DAC·DDC masks progress (max_K of raw·M = 10 here); v1.1: M = NC·DAC (max 40)
    np.testing.assert_array_equal(a["ep"], [1.0, 1.0, 0.0, 0.8])
    np.testing.assert_array_equal(b["ep"], [0.25, 0.5, 1.0, 0.2])
    np.testing.assert_array_equal(a["pdms"], np.array([1.0, 0.5, 0.0, 0.5]) * np.array([12.0, 10.0, 12.0, 6.0]) / 12)
    np.testing.assert_array_equal(a["ddc"], values["ddc"])  # sub-scores stored as measured
    # below the 5 m threshold: 1, or 0 where M = 0
    low = apply_rule(wote, values, raw / 10, 99.0, ())
    np.testing.assert_array_equal(low["ep"], [1.0, 1.0, 0.0, 1.0])


def test_wote_ddc_windows_over_the_anchor_axis():
    """NAVSIM v1.0's DDC (WoTE): anchor i sums the oncoming travel of anchors i−h … i, step by step, then takes the
    worst step; v1.1 sums anchor i's own steps t−h … t."""
    oncoming = np.zeros((5, 4))
    oncoming[0, 2] = 1.5  # anchor 0 alone: 1.5 m at one step
    oncoming[3, 2] = 1.0  # anchor 3: 1 m at the same step
    oncoming[4, 0] = 0.5
    got = ddc_v1_0(oncoming, 2, 2.0, 6.0)  # window of 3 anchors
    # anchor 1, 2: window {0,1}, {0,1,2} → 1.5 at step 2 (< 2 → 1); anchor 3: {1,2,3} → 1.0; anchor 4: {2,3,4} → 1.0
    np.testing.assert_array_equal(got, [1.0, 1.0, 1.0, 1.0, 1.0])
    oncoming[2, 2] = 0.6  # now anchors 2 ({0,1,2}: 2.1) and 3 ({1,2,3}: 1.6) and 4 ({2,3,4}: 1.6)
    np.testing.assert_array_equal(ddc_v1_0(oncoming, 2, 2.0, 6.0), [1.0, 1.0, 0.5, 1.0, 1.0])
    oncoming[1, 2] = 5.0  # anchors 1, 2, 3 see ≥ 6 m → 0; anchor 0 only itself (1.5) → 1; anchor 4: {2,3,4} 1.6 → 1
    np.testing.assert_array_equal(ddc_v1_0(oncoming, 2, 2.0, 6.0), [1.0, 0.0, 0.0, 0.0, 1.0])
    # through the rule (h = 1 s / 0.1 s = 10 anchors, so anchor 4 sees all five: 8.1 m): DDC replaced, multiplying
    # into EP's mask and the score
    values = {"nc": np.ones(5), "dac": np.ones(5), "ddc": np.ones(5), "ep": np.zeros(5), "ttc": np.ones(5),
              "comfort": np.ones(5)}
    out = apply_rule(LabelSettings("pdms", "pool", rule="wote"), values, np.full(5, 10.0), 0.0, (), oncoming_m=oncoming)
    np.testing.assert_array_equal(out["ddc"], [1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(out["pdms"], [1.0, 0.0, 0.0, 0.0, 0.0])


def test_rule_settings_are_checked_and_named():
    assert LabelSettings("epdms", "gen_gt", rule="ztrs").name(8192) == "epdms-gen_gt-hf_on-ec_none-ztrs-k8192"
    assert LabelSettings("pdms", "pool", rule="wote").name(256) == "pdms-pool-hf_off-ec_none-wote-k256"
    assert LabelSettings("epdms", "gen_gt").name(8192) == "epdms-gen_gt-hf_on-ec_none-k8192"  # navsim: as before
    for bad in (dict(metric="pdms", rule="ztrs"), dict(metric="epdms", rule="ztrs", ec="expert"),
                dict(metric="pdms", rule="wote"), dict(metric="epdms", progress_mode="pool", rule="wote"),
                dict(metric="epdms", rule="other")):
        with pytest.raises(ConfigError):
            LabelSettings(**bad)


# -- 10 Hz entries: their own 40 poses ------------------------------------------------------------
def test_10hz_entries_are_simulated_from_their_own_poses(set_a_cached):
    """A 40-pose entry goes through Sampling(40, 0.1); its scores differ from its 2 Hz rows where the poses between
    them do, and equal them where the 40 poses are the 2 Hz ones linearly interpolated."""
    from clear_data.trajectory.imports import upsample_to_10hz

    assert entry_sampling(np.zeros((2, 40, 3))) == Sampling(40, 0.1) and entry_sampling(np.zeros((2, 8, 3))) == CANDIDATE_SAMPLING
    with pytest.raises(ShapeError):
        entry_sampling(np.zeros((2, 20, 3)))
    caches = caches_of(set_a_cached, EPDMS)
    token = sorted(caches)[0]
    t = np.arange(1, 41) * 0.1
    speed = np.array([4.0, 8.0, 12.0])[:, None]
    straight = np.zeros((3, 40, 3))
    straight[..., 0] = speed * t
    weave = straight.copy()  # 1 m lateral sine between the 2 Hz instants: zero at every t = 0.5 k
    weave[..., 1] = np.sin(2 * np.pi * t / 0.5)
    native, _ = score_entries(LabelSettings("epdms"), caches[token], weave)
    rows, _ = score_entries(LabelSettings("epdms"), caches[token], weave[:, 4::5])
    assert not np.array_equal(native.values["epdms"], rows.values["epdms"])  # the weave is seen at 10 Hz only
    direct = score_candidates(EPDMS, caches[token], weave, candidate_sampling=Sampling(40, 0.1))
    np.testing.assert_array_equal(native.values["epdms"], direct.values["epdms"])
    # linear 10 Hz poses are the 2 Hz knots' own interpolation: the same simulation up to interpolation rounding
    linear, _ = score_entries(LabelSettings("epdms"), caches[token], upsample_to_10hz(straight[:, 4::5]))
    coarse, _ = score_entries(LabelSettings("epdms"), caches[token], straight[:, 4::5])
    for column in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc"):
        np.testing.assert_array_equal(linear.values[column], coarse.values[column], err_msg=column)
    np.testing.assert_allclose(linear.values["epdms"], coarse.values["epdms"], rtol=0, atol=1e-6)


ORACLES = Path(__file__).resolve().parent / "data" / "consumer_oracles"


def test_10hz_entries_against_ztrs_generator_on_set_a(set_a_cached):
    """ZTRS d560cd8's generator (``pdm_score_full_v2``, NAVSIM >= 2.2's scorer, ``PROGRESS_MODE=gen_gt``) on set_a with
    256 kinematic rollouts at 10 Hz (``tests/data/consumer_oracles``): every sub-score but EP equal as float16, bit
    for bit, the rule's ones included (scene f7b49fc9…'s human fails TTC and LK); EP and ``pdm_score`` equal wherever
    its PDM-Closed reference (NAVSIM >= 2.2's metric caching) agrees with v2.0's, which set_a's official run used."""
    from clear_data.labels.exports import GTRS_KEYS
    from clear_data.trajectory.kinematic import sample_trajectories

    vocab = sample_trajectories(256, seed=1, num_poses=40, dt_s=0.1).poses.astype(np.float32)
    caches = caches_of(set_a_cached, EPDMS)
    settings = LabelSettings("epdms", "gen_gt", rule="ztrs")
    with np.load(ORACLES / "ztrs_set_a_k256.npz") as data:
        theirs = {item: data[item] for item in data.files}
    tokens = sorted({item.split("/")[0] for item in theirs})
    assert tokens == sorted(caches)
    same, filtered = {"ego_progress": 0, "pdm_score": 0}, 0
    for token in tokens:
        labels, _ = score_entries(settings, caches[token], vocab)
        filtered += bool(labels.human_failed)
        for key, name in GTRS_KEYS:
            got, want = labels.values["epdms" if name == "score" else name].astype(np.float16), theirs[f"{token}/{key}"]
            if key in same:
                same[key] += int((got == want).sum())
            else:
                assert np.array_equal(got, want), (token, key, int((got != want).sum()))
    assert filtered == 1
    assert min(same.values()) >= 2387, same  # of 3,584 (README: the PDM-Closed reference)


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
