"""NAVSIM v1.1 PDM score of simulated proposals (spec §9-§12), every metric batched over proposals.

``proposal_metrics`` computes the per-proposal sub-scores; the EP normalisation and the final
aggregation are separate pure functions so that v2 (EPDMS) can reuse the metrics with its own
aggregation. Two EP modes:

* ``pool``: normalise over all proposals scored together, as PDM-Closed scores its 15;
* ``paired``: normalise each candidate against one reference only, as the official evaluation
  scores the batch [PDM-Closed, candidate]: ``EP_i = masked_i / max(masked_ref, masked_i)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clear_data.errors import ConfigError, ShapeError
from clear_data.pdm import config
from clear_data.pdm.spatial.drivable import DrivableIndex, is_in_layer
from clear_data.pdm.scoring.metrics.collision import no_at_fault_collision, object_boxes, overlapping_pairs
from clear_data.pdm.scoring.metrics.comfort import comfort
from clear_data.pdm.scoring.metrics.driving_direction import driving_direction_compliance
from clear_data.pdm.scoring.areas import ego_areas
from clear_data.pdm.scoring.footprint import ego_footprint
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.scoring.metrics.ttc import time_to_collision
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.records import Observation


@dataclass(frozen=True)
class ScoringContext:
    """The metric-cache pieces one scene's proposals are scored against."""

    observation: Observation
    drivable: DrivableIndex
    centerline: PDMPath
    route_lane_ids: tuple[str, ...]
    collided_track_ids: tuple[str, ...] = ()  # ignored by NC and TTC from the start (PDM-Closed's own observation)


@dataclass(frozen=True)
class ProposalMetrics:
    """Sub-scores before EP normalisation, (N,) each, plus where each failure first happened."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ttc: np.ndarray
    comfort: np.ndarray
    progress_raw: np.ndarray  # m along the centreline, ≥ 0
    collision_time_idx: np.ndarray  # float step, inf if none
    collision_token: np.ndarray  # str, "" if none
    ttc_time_idx: np.ndarray  # float step, inf if none
    off_road_time_idx: np.ndarray  # float step of the first non-drivable corner, inf if none

    @property
    def multiplicative(self) -> np.ndarray:
        return self.nc * self.dac


@dataclass(frozen=True)
class PdmScores:
    """PDMS per proposal with its sub-scores and provenance; (N,) arrays."""

    metrics: ProposalMetrics
    ep: np.ndarray
    pdms: np.ndarray
    nc: np.ndarray = field(init=False)
    dac: np.ndarray = field(init=False)
    ddc: np.ndarray = field(init=False)
    ttc: np.ndarray = field(init=False)
    comfort: np.ndarray = field(init=False)
    progress_raw: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        for name in ("nc", "dac", "ddc", "ttc", "comfort", "progress_raw"):
            object.__setattr__(self, name, getattr(self.metrics, name))


def check_states(states: np.ndarray, sampling: config.Sampling, caller: str = "score_proposals") -> np.ndarray:
    """Simulated states as float64 (N, 41, 11), refused with the offending proposals if misshapen or non-finite."""
    states = np.asarray(states, dtype=np.float64)
    expected = (sampling.num_poses + 1, config.STATE_SIZE)
    if states.ndim != 3 or states.shape[1:] != expected:
        raise ShapeError(f"{caller}: states must be (N, {expected[0]}, {expected[1]}), got {states.shape}")
    if not np.isfinite(states).all():
        bad = np.unique(np.nonzero(~np.isfinite(states))[0])
        raise ShapeError(f"{caller}: non-finite states in proposals {bad[:20].tolist()}")
    return states


def proposal_metrics(states, context: ScoringContext, scorer: config.ScorerConfig = config.ScorerConfig(),
                     sampling: config.Sampling = config.PROPOSAL_SAMPLING) -> ProposalMetrics:
    """Every v1 sub-score of simulated proposals.  states (N, T, 11) → (N,) fields"""
    states = check_states(states, sampling)
    obs = context.observation
    N, T = states.shape[:2]
    ego = ego_footprint(states)
    coords = ego.coords  # (N, T, 5, 2)
    areas = ego_areas(context.drivable, coords, context.route_lane_ids)
    boxes = object_boxes(obs, context.collided_track_ids)
    pairs = overlapping_pairs(ego, obs, boxes)
    collision = no_at_fault_collision(states, ego, obs, boxes, areas.multiple_lanes, areas.non_drivable, pairs)
    in_intersection = is_in_layer(context.drivable, states[..., [config.X, config.Y]], config.INTERSECTION)  # (N, T)
    ttc = time_to_collision(states, ego, obs, boxes, pairs, areas.multiple_lanes, areas.non_drivable, in_intersection,
                            stopped_speed=scorer.stopped_speed_threshold_mps, interval_s=sampling.interval_s)
    off_road = areas.non_drivable.any(axis=-1)
    ddc = driving_direction_compliance(coords, areas.oncoming, scorer.driving_direction_horizon_s, sampling.interval_s,
                                       scorer.driving_direction_compliance_threshold_m,
                                       scorer.driving_direction_violation_threshold_m)
    tokens = np.append(obs.tokens.astype(str), "")
    return ProposalMetrics(
        nc=collision.nc,
        dac=np.where(off_road, 0.0, 1.0),
        ddc=ddc,
        ttc=ttc.ttc,
        comfort=comfort(states, sampling.interval_s),
        progress_raw=ego_progress(coords, context.centerline),
        collision_time_idx=collision.time_idx,
        collision_token=tokens[collision.token_idx],
        ttc_time_idx=ttc.time_idx,
        off_road_time_idx=np.where(off_road, np.argmax(areas.non_drivable, axis=-1), np.inf),
    )


def ep_pool(progress_raw: np.ndarray, multiplicative: np.ndarray, threshold_m: float = 5.0) -> np.ndarray:
    """EP normalised over all proposals together (PDMScorer._aggregate_scores).  (N,) → (N,)"""
    masked = progress_raw * multiplicative
    best = np.max(masked)
    if best > threshold_m:
        return masked / best
    return np.where(multiplicative == 0.0, 0.0, 1.0)


def ep_paired(progress_raw: np.ndarray, multiplicative: np.ndarray, reference_masked, threshold_m: float = 5.0) -> np.ndarray:
    """EP of each proposal scored in a batch of two with a reference of masked progress ``reference_masked``.  (N,)"""
    masked = progress_raw * multiplicative
    best = np.maximum(np.asarray(reference_masked, dtype=np.float64), masked)
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = masked / best
    return np.where(best > threshold_m, normalised, np.where(multiplicative == 0.0, 0.0, 1.0))


def aggregate_pdms(metrics: ProposalMetrics, ep: np.ndarray, scorer: config.ScorerConfig = config.ScorerConfig()) -> np.ndarray:
    """``NC·DAC·(w_p·EP + w_t·TTC + w_c·C + w_d·DDC) / Σw``, summed in the official row order."""
    weights = (scorer.progress_weight, scorer.ttc_weight, scorer.comfort_weight, scorer.driving_direction_weight)
    weighted = ep * weights[0] + metrics.ttc * weights[1]
    weighted = weighted + metrics.comfort * weights[2]
    weighted = weighted + metrics.ddc * weights[3]
    weighted = weighted / np.sum(np.asarray(weights, dtype=np.float64))
    return metrics.multiplicative * weighted


def score_proposals(states, context: ScoringContext, mode: str = "pool", reference_masked_progress=None,
                    scorer: config.ScorerConfig = config.ScorerConfig(),
                    sampling: config.Sampling = config.PROPOSAL_SAMPLING) -> PdmScores:
    """PDMS of simulated proposals (N, 41, 11).

    ``mode="pool"`` normalises EP over the N proposals; ``mode="paired"`` against
    ``reference_masked_progress`` (scalar or (N,)): the reference's raw progress · NC · DAC.
    """
    metrics = proposal_metrics(states, context, scorer, sampling)
    if mode == "pool":
        ep = ep_pool(metrics.progress_raw, metrics.multiplicative, scorer.progress_distance_threshold_m)
    elif mode == "paired":
        if reference_masked_progress is None:
            raise ConfigError("score_proposals: mode='paired' needs reference_masked_progress")
        ep = ep_paired(metrics.progress_raw, metrics.multiplicative, reference_masked_progress,
                       scorer.progress_distance_threshold_m)
    else:
        raise ConfigError(f"score_proposals: mode must be 'pool' or 'paired', got {mode!r}")
    return PdmScores(metrics, ep, aggregate_pdms(metrics, ep, scorer))
