"""Score candidate trajectories of one scene as the official NAVSIM v2 one-stage evaluation does.

The official ``pdm_score`` simulates and scores [PDM-Closed, candidate] per candidate, then the
human trajectory alone for the penalty filter, all against the log-replay observation. Only EP
couples a candidate to the reference, so here the reference, the human and all N candidates
are simulated once and scored in one batch, and EP pairs each candidate with the reference.

EC needs the same candidate's states in the preceding scene of the log: pass them as
``previous`` or add EC afterwards with ``with_extended_comfort`` (two passes over a log).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import ego_center_pose
from clear_data.pdm.config import NAVSIM_V2, PdmConfig
from clear_data.pdm.spatial.drivable import DrivableIndex, index_drivable_map
from clear_data.pdm.scoring.epdms import FILTERED_METRICS, apply_human_filter, ep_v2, epdms, human_zero_metrics, proposal_metrics_v2
from clear_data.pdm.cache.metric_cache_v2 import ORIGINAL, MetricCacheV2
from clear_data.pdm.scoring.metrics.extended_comfort import extended_comfort
from clear_data.pdm.scoring.metrics.history_comfort import history_states
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.scoring.scorer import ScoringContext
from clear_data.pdm.simulation.simulator import simulate
from clear_data.pdm.simulation.trajectory import candidate_poses, sample_poses, sample_times_us


@dataclass(frozen=True)
class PreviousFrame:
    """The preceding adjacent scene's simulated candidate states, row k = candidate k (NaN rows: absent)."""

    states: np.ndarray  # (N, 41, 11)
    time_us: int  # that scene's start (current frame) timestamp


@dataclass(frozen=True)
class EpdmsScores:
    """EPDMS of N candidates with sub-scores (after the human filter) and raw provenance, (N,) each."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    tlc: np.ndarray
    ep: np.ndarray
    ttc: np.ndarray
    lk: np.ndarray
    hc: np.ndarray
    ec: np.ndarray  # NaN without a previous frame
    epdms: np.ndarray  # / 16 where EC exists, / 14 where it is NaN
    progress_m: np.ndarray  # raw progress along the PDM-Closed centreline, ≥ 0
    collision_step: np.ndarray  # 0.1 s step of the first at-fault collision, -1 if none (before the filter)
    collision_token: np.ndarray  # its track token, "" if none
    ttc_step: np.ndarray  # first TTC violation step (≤ 31), -1 if none
    off_road_step: np.ndarray  # first step with a corner off the drivable area, -1 if none
    red_light_step: np.ndarray  # first step touching a red light, -1 if none
    red_light_token: np.ndarray  # "red_light_<connector>", "" if none
    reference_masked_progress: float  # PDM-Closed raw progress · NC · DAC · TLC · DDC (EP's other operand)
    human_failed: tuple[str, ...]  # metrics the human scored 0 on: set to 1 for every candidate
    human_filter_applied: bool  # the filter ran (switched on and the scene is original)
    time_us: int  # scene start, for pairing EC with the next scene
    states: np.ndarray  # (N, 41, 11) simulated candidate states (EC of the next scene uses them)


def _steps(time_idx: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(time_idx), time_idx, -1).astype(np.int64)


def scoring_context_v2(cache: MetricCacheV2, index: DrivableIndex | None = None) -> ScoringContext:
    core = cache.core
    if index is None:
        index = index_drivable_map(core.drivable, ego_center_pose(core.ego.rear_axle)[:2])
    return ScoringContext(core.observation, index, PDMPath.from_poses(core.centerline), core.route_lane_ids)


def reference_and_human_states(cache: MetricCacheV2, config: PdmConfig = NAVSIM_V2) -> np.ndarray:
    """PDM-Closed at the 41 proposal instants and, if cached, the human trajectory, simulated.  → (1 or 2, 41, 11)

    Simulated together whether or not the filter runs, so the reference's floats depend on the
    cache only (a batch's BLAS path can move the last bit).
    """
    core, sampling = cache.core, config.proposal_sampling
    sample_t = sample_times_us(core.ego.time_us, sampling)
    reference = sample_poses(core.pdm_closed_time_us, core.pdm_closed_poses[None], sample_t)[..., :3]  # (1, 41, 3)
    if cache.human_poses is not None:
        reference = np.concatenate([reference, candidate_poses(cache.human_poses[None], core.ego, sampling)])
    return simulate(reference, core.ego)


def score_candidates_v2(cache: MetricCacheV2, poses: np.ndarray, config: PdmConfig = NAVSIM_V2, human_filter: bool = True,
                        previous: PreviousFrame | None = None, context: ScoringContext | None = None) -> EpdmsScores:
    """EPDMS of candidates (N, 8, 3) given in the ego rear-axle frame at t = 0.5 … 4 s.

    ``human_filter``: the penalty filter (official default on; it never runs on synthetic
    scenes). ``previous``: the preceding adjacent scene's candidate states, for EC.
    """
    context = context if context is not None else scoring_context_v2(cache)
    ego, sampling, scorer = cache.ego, config.proposal_sampling, config.scorer
    candidates = simulate(candidate_poses(poses, ego, sampling), ego)  # (N, 41, 11)
    use_filter = human_filter and cache.scene_type == ORIGINAL and cache.human_poses is not None
    fixed = reference_and_human_states(cache, config)  # (1 or 2, 41, 11): PDM-Closed, then the human if any
    first = 2 if use_filter else 1
    states = np.concatenate([fixed[:first], candidates])  # (first + N, 41, 11)
    history = history_states(cache.past_time_us, cache.past_states, sampling.interval_s)
    metrics = proposal_metrics_v2(states, context, history, scorer, sampling)  # HC of rows < first: unused
    reference_masked = float(metrics.progress_raw[0] * metrics.multiplicative[0])
    cand = metrics.rows(slice(first, None))
    threshold = scorer.progress_distance_threshold_m
    values = {name: getattr(cand, name) for name in FILTERED_METRICS if name != "ep"}
    values["ep"] = ep_v2(cand.progress_raw, cand.multiplicative, reference_masked, threshold)
    failed: tuple[str, ...] = ()
    if use_filter:
        human = metrics.rows(slice(1, 2))
        # scored alone: no history (HC = 1) and EP normalised by itself
        human_values = {name: float(getattr(human, name)[0]) for name in FILTERED_METRICS if name not in ("ep", "hc")}
        human_values["hc"] = 1.0
        human_values["ep"] = float(ep_v2(human.progress_raw, human.multiplicative, None, threshold)[0])
        failed = human_zero_metrics(human_values)
        values = apply_human_filter(values, failed)
    ec = np.full(len(candidates), np.nan)
    if previous is not None:
        ec = extended_comfort(candidates, previous.states, _gap_s(cache.ego.time_us, previous.time_us), sampling.interval_s)
    return EpdmsScores(
        **values, ec=ec, epdms=epdms(**values, ec=ec, scorer=scorer),
        progress_m=cand.progress_raw,
        collision_step=_steps(cand.collision_time_idx), collision_token=cand.collision_token,
        ttc_step=_steps(cand.ttc_time_idx), off_road_step=_steps(cand.off_road_time_idx),
        red_light_step=_steps(cand.red_light_time_idx), red_light_token=cand.red_light_token,
        reference_masked_progress=reference_masked, human_failed=failed, human_filter_applied=use_filter,
        time_us=int(cache.ego.time_us), states=candidates,
    )


def _gap_s(time_us: int, previous_time_us: int) -> float:
    """Δτ as the one-stage script computes it: ``timepoint.time_s`` (µs · 1e-6) of each, subtracted."""
    return int(time_us) * 1e-6 - int(previous_time_us) * 1e-6


def previous_frame(previous: EpdmsScores, previous_ids, candidate_ids) -> PreviousFrame:
    """The preceding scene's states re-ordered to this scene's candidate ids (``--ec-pairs same-id``).

    Row i holds the previous scene's candidate with id ``candidate_ids[i]``, NaN where it has none
    (that candidate's EC is then NaN and its EPDMS uses the denominator 14).
    """
    previous_ids = np.asarray(previous_ids)
    if len(previous_ids) != len(previous.states) or len(np.unique(previous_ids)) != len(previous_ids):
        raise ShapeError(f"previous_frame: {len(previous_ids)} ids for {len(previous.states)} rows, ids must be unique")
    order = np.argsort(previous_ids, kind="stable")
    wanted = np.asarray(candidate_ids)
    at = np.clip(np.searchsorted(previous_ids[order], wanted), 0, len(order) - 1) if len(order) else np.zeros(len(wanted), int)
    found = (previous_ids[order][at] == wanted) if len(order) else np.zeros(len(wanted), bool)
    states = np.full((len(wanted),) + previous.states.shape[1:], np.nan)
    states[found] = previous.states[order[at[found]]]
    return PreviousFrame(states, previous.time_us)


def with_extended_comfort(scores: EpdmsScores, previous: EpdmsScores | PreviousFrame,
                          config: PdmConfig = NAVSIM_V2) -> EpdmsScores:
    """Add EC against the preceding adjacent scene's scores (same candidate rows) and recompute EPDMS."""
    if previous.states.shape != scores.states.shape:
        raise ShapeError(f"with_extended_comfort: previous states {previous.states.shape}, need {scores.states.shape}; "
                         "align the previous scene's rows to this scene's candidate ids (NaN rows where absent)")
    ec = extended_comfort(scores.states, previous.states, _gap_s(scores.time_us, previous.time_us),
                          config.proposal_sampling.interval_s)
    values = {name: getattr(scores, name) for name in FILTERED_METRICS}
    return replace(scores, ec=ec, epdms=epdms(**values, ec=ec, scorer=config.scorer))
