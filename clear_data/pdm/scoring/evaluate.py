"""Score candidate trajectories of one scene as the official NAVSIM v1.1 evaluation does.

The official ``pdm_score`` simulates and scores the batch [PDM-Closed, candidate] for every
candidate. Everything but EP is per proposal, so the reference is simulated and scored once and
all N candidates are simulated and scored in one batch; EP then pairs each candidate with the
reference only (never with the rest of the pool).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.geometry import ego_center_pose
from clear_data.pdm.config import NAVSIM_V1, PdmConfig
from clear_data.pdm.spatial.drivable import DrivableIndex, index_drivable_map
from clear_data.pdm.cache.metric_cache import MetricCache
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.scoring.scorer import ScoringContext, aggregate_pdms, ep_paired, proposal_metrics
from clear_data.pdm.simulation.simulator import simulate_batches
from clear_data.pdm.simulation.trajectory import candidate_poses, sample_poses, sample_times_us


@dataclass(frozen=True)
class CandidateScores:
    """PDMS of N candidates with sub-scores and provenance, (N,) each."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ep: np.ndarray
    ttc: np.ndarray
    comfort: np.ndarray
    pdms: np.ndarray
    progress_m: np.ndarray  # raw progress along the PDM-Closed centreline, ≥ 0
    collision_step: np.ndarray  # 0.1 s step of the first at-fault collision, -1 if none
    collision_token: np.ndarray  # its track token, "" if none
    ttc_step: np.ndarray  # first TTC violation step, -1 if none
    off_road_step: np.ndarray  # first step with a corner off the drivable area, -1 if none
    reference_masked_progress: float  # PDM-Closed raw progress · NC · DAC (EP's other operand)
    states: np.ndarray  # (N, 41, 11) simulated candidate states


def _steps(time_idx: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(time_idx), time_idx, -1).astype(np.int64)


def scoring_context(cache: MetricCache, index: DrivableIndex | None = None) -> ScoringContext:
    if index is None:
        index = index_drivable_map(cache.drivable, ego_center_pose(cache.ego.rear_axle)[:2])
    return ScoringContext(cache.observation, index, PDMPath.from_poses(cache.centerline), cache.route_lane_ids)


def reference_poses(cache: MetricCache, config: PdmConfig = NAVSIM_V1) -> np.ndarray:
    """The PDM-Closed trajectory sampled at the 41 proposal instants.  → (1, 41, 3)"""
    sample_t = sample_times_us(cache.ego.time_us, config.proposal_sampling)
    return sample_poses(cache.pdm_closed_time_us, cache.pdm_closed_poses[None], sample_t)


def score_candidates(cache: MetricCache, poses: np.ndarray, config: PdmConfig = NAVSIM_V1,
                     context: ScoringContext | None = None) -> CandidateScores:
    """PDMS of candidates (N, 8, 3) given in the ego rear-axle frame at t = 0.5 … 4 s."""
    context = context if context is not None else scoring_context(cache)
    reference, candidates = simulate_batches(  # (1, 41, 11), (N, 41, 11): each as a lone ``simulate`` call
        [reference_poses(cache, config), candidate_poses(poses, cache.ego, config.proposal_sampling)], cache.ego)
    states = np.concatenate([reference, candidates])  # (1 + N, 41, 11)
    metrics = proposal_metrics(states, context, config.scorer, config.proposal_sampling)
    reference_masked = float(metrics.progress_raw[0] * metrics.multiplicative[0])
    cand = _slice(metrics, slice(1, None))
    ep = ep_paired(cand.progress_raw, cand.multiplicative, reference_masked, config.scorer.progress_distance_threshold_m)
    return CandidateScores(
        nc=cand.nc, dac=cand.dac, ddc=cand.ddc, ep=ep, ttc=cand.ttc, comfort=cand.comfort,
        pdms=aggregate_pdms(cand, ep, config.scorer),
        progress_m=cand.progress_raw,
        collision_step=_steps(cand.collision_time_idx),
        collision_token=cand.collision_token,
        ttc_step=_steps(cand.ttc_time_idx),
        off_road_step=_steps(cand.off_road_time_idx),
        reference_masked_progress=reference_masked,
        states=candidates,
    )


def _slice(metrics, rows):
    from dataclasses import fields, replace

    return replace(metrics, **{f.name: getattr(metrics, f.name)[rows] for f in fields(metrics)})
