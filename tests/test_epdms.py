"""EPDMS (NAVSIM v2 one-stage) end to end against the official scores of every set_a candidate.

Everything is ours: the v2 metric cache built from the ingested logs and maps (PDM-Closed v2,
41-map observation with route red lights, log replay, human and past trajectories), the
simulation of the candidate poses and the scoring. Reference: expected_v2.parquet (official
v2 code, ../shared/conformance/set_a/README_v2.md).
"""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from clear_data.maps.api import load_map_api
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.cache.table import caches_from_table, caches_to_table
from clear_data.pdm.scoring.batch import scoring_context
from clear_data.pdm.scoring.evaluate import previous_frame, score_candidates, with_extended_comfort
from clear_data.pdm.versions import EPDMS

SPLIT = "synthetic"
EXACT = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")


@pytest.fixture(scope="module")
def official(set_a):
    expected = pq.read_table(set_a / "expected_v2.parquet").to_pandas()
    candidates = pq.read_table(set_a / "candidates.parquet").to_pandas()
    closed = {r["scene_token"]: r for r in pq.read_table(set_a / "pdm_closed_v2.parquet").to_pylist()}
    return expected, candidates, closed


@pytest.fixture(scope="module")
def caches(set_a_dataset, official):
    _, _, closed = official
    out = {}
    for log in sorted({r["log_name"] for r in closed.values()}):
        for scene in log_scene_inputs(set_a_dataset, SPLIT, log, set(closed)):
            out[scene.token] = EPDMS.build_cache(scene, load_map_api(set_a_dataset, scene.map_location))
    return out


@pytest.fixture(scope="module")
def scored(caches, official):
    """Per scene: (expected rows by candidate id, poses (N, 8, 3), scores with the filter, scores without)."""
    expected, candidates, _ = official
    out = {}
    for token, (cache, index) in caches.items():
        exp = expected[expected.scene_token == token].sort_values("candidate_id").reset_index(drop=True)
        rows = candidates[candidates.scene_token == token].set_index("candidate_id").loc[exp.candidate_id]
        poses = np.stack([np.stack(p) for p in rows.poses])
        context = scoring_context(cache, index)
        out[token] = (exp, poses, score_candidates(EPDMS, cache, poses, context=context),
                      score_candidates(EPDMS, cache, poses, human_filter=False, context=context))
    return out


def _gather(scored, name, column, which=2):
    mine = np.concatenate([v[which][name] for v in scored.values()])
    theirs = np.concatenate([v[0][column].to_numpy() for v in scored.values()])
    return mine, theirs


def test_every_candidate_is_scored(scored):
    assert sum(len(v[0]) for v in scored.values()) == 2078


def test_metric_cache_matches_the_official_one(caches, official):
    _, _, closed = official
    for token, (cache, _) in caches.items():
        want = closed[token]
        assert cache.scene_type == want["scene_type"] == 0
        assert cache.observation.num_steps == want["n_observation_maps"] == 41
        assert np.abs(cache.human_poses - np.asarray(want["human_trajectory"])).max() <= 1e-9, token  # ulps of inv()
        assert cache.past.time_us.tolist() == want["past_human_time_us"]
        assert np.array_equal(cache.past.states[:, :3], np.asarray(want["past_human_rear_axle"]))
        obs = cache.observation
        per_step = [sorted(obs.red_light_tokens[obs.red_light_present[t]].tolist()) for t in range(41)]
        assert per_step == [sorted(s) for s in want["red_light_tokens_per_t"]], token
        assert np.abs(cache.pdm_closed_poses - np.asarray(want["pdm_closed_rear_axle"])).max() <= 1e-9, token


def test_red_lights_turn_on_after_t0_in_the_logged_future(caches):
    """cbde2a0e65993ae3: its lights turn red at iteration 2, so the maps hold them from index 10 on."""
    obs = caches["cbde2a0e65993ae3"][0].observation
    steps = np.flatnonzero(obs.red_light_present.any(axis=1))
    assert steps[0] == 10 and steps[-1] == 40


@pytest.mark.parametrize("metric", EXACT)
def test_sub_scores_equal_the_official_ones(scored, metric):
    mine, official = _gather(scored, metric, metric)
    bad = np.flatnonzero(mine != official)
    assert len(bad) == 0, f"{metric}: {len(bad)} of {len(mine)} differ, e.g. rows {bad[:10]}"


@pytest.mark.parametrize("metric", EXACT)
def test_without_the_human_filter_the_raw_scores_come_back(scored, metric):
    mine, official = _gather(scored, metric, f"raw_{metric}", which=3)
    assert np.array_equal(mine, official), f"raw {metric}: {np.sum(mine != official)} differ"


def test_ep_and_epdms_without_ec(scored):
    for name, column in (("ep", "ep"), ("epdms", "epdms_ec_nan"), ("progress_m", "progress_raw_pred")):
        mine, official = _gather(scored, name, column)
        np.testing.assert_allclose(mine, official, rtol=0, atol=1e-6, err_msg=name)
    mine, _ = _gather(scored, "ec", "ec")
    assert np.isnan(mine).all()


def test_the_human_filter_fires_where_the_expert_fails(scored):
    for token, (exp, _, with_filter, without) in scored.items():
        human_zero = tuple(m for m in EXACT if exp[f"human_{m}"].iloc[0] == 0.0)
        assert with_filter.human_failed == human_zero, token
        assert with_filter.human_filter_applied and not without.human_filter_applied
    exp, _, with_filter, without = scored["f7b49fc99acbe8f8"]
    assert with_filter.human_failed == ("ttc", "lk")
    assert (without["ttc"] == 0).sum() > 0 and (with_filter["ttc"] == 1).all() and (with_filter["lk"] == 1).all()


def test_provenance_matches_the_official_diagnostics(scored):
    for which, column in (("collision_step", "collision_time_idx"), ("ttc_step", "ttc_time_idx")):
        mine, official = _gather(scored, which, column)
        assert np.array_equal(mine, np.where(np.isfinite(official), official, -1)), which
    for _, _, s, raw in scored.values():
        assert np.array_equal(s["red_light_step"] >= 0, raw["tlc"] == 0)
        assert np.array_equal(s["red_light_token"] != "", raw["tlc"] == 0)
        assert np.array_equal(s["off_road_step"] >= 0, raw["dac"] == 0)
        assert np.all(s["ttc_step"] <= 31)


def test_extended_comfort_with_same_id_pairs(scored, caches, set_a_dataset):
    scenes = set_a_dataset.read("scenes", columns=["scene_token", "prev_scene_token"])
    scenes = scenes.filter(pc.is_valid(scenes["prev_scene_token"])).to_pylist()
    pairs = {r["scene_token"]: r["prev_scene_token"] for r in scenes if r["scene_token"] in scored}
    assert pairs == {"22c09c777384603f": "3f084977e164b9f6", "3f084977e164b9f6": "cbde2a0e65993ae3"}
    n_ec = 0
    for token, (exp, poses, s, _) in scored.items():
        if token not in pairs:
            assert exp.ec.isna().all()
            continue
        assert (exp.ec_prev_token == pairs[token]).all()
        prev_exp, _, prev_scores, _ = scored[pairs[token]]
        previous = previous_frame(prev_scores, prev_exp.candidate_id.to_numpy(), exp.candidate_id.to_numpy())
        assert np.isnan(previous.states).all(axis=(1, 2)).sum() == len(exp) - np.isfinite(exp.ec).sum()
        paired = with_extended_comfort(EPDMS, s, previous)
        assert np.array_equal(paired["ec"], exp.ec.to_numpy(), equal_nan=True), token
        np.testing.assert_allclose(paired["epdms"], exp.epdms.to_numpy(), rtol=0, atol=1e-6)
        n_ec += int(np.isfinite(paired["ec"]).sum())
        # the same through score_candidates_v2(previous=...)
        cache, index = caches[token]
        again = score_candidates(EPDMS, cache, poses, previous=previous, context=scoring_context(cache, index))
        assert again["ec"].tobytes() == paired["ec"].tobytes() and again["epdms"].tobytes() == paired["epdms"].tobytes()
    assert n_ec == 302


def test_metric_cache_table_round_trip_scores_identically(caches, scored, set_a_dataset, tmp_path):
    from clear_data.tables import Dataset

    tokens = ["f7b49fc99acbe8f8", "cbde2a0e65993ae3"]
    dataset = Dataset(tmp_path)
    writer = dataset.begin("metric_cache_v2", "log")
    writer.write("metric_cache_v2", caches_to_table([caches[t][0] for t in tokens], "metric_cache_v2"), {"split": SPLIT})
    writer.commit({})
    back = caches_from_table(dataset.read_shard("metric_cache_v2", "log", {"split": SPLIT}))
    for token, cache in zip(tokens, back):
        _, poses, s, _ = scored[token]
        again = score_candidates(EPDMS, cache, poses)
        for name in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "epdms"):
            assert again[name].tobytes() == s[name].tobytes(), (token, name)
        assert again.states.tobytes() == s.states.tobytes()
        assert again.human_failed == s.human_failed
