"""NAVSIM v2 Extended PDM Score (EPDMS, epdms-v2.md §1, §4): sub-scores, EP rule, human filter, aggregation.

The single implementation of every v2 metric; PDM-Closed's internal v2 scorer
(``closed_scoring``) and the candidate evaluation (``evaluate_v2``) both call it.

* multiplicative: NC, DAC (unchanged from v1), DDC (intersection steps excluded), TLC;
* weighted: EP (unmasked numerator, masked maximum, clipped; ≤ 5 m gives 1), TTC (t ≤ 31),
  LK, HC (logged past + simulation) and EC (two frames; absent → weight 0).

EPDMS = NC·DAC·DDC·TLC·(5·EP + 5·TTC + 2·LK + 2·HC + 2·EC) / 16, or / 14 without EC.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from clear_data.pdm import config
from clear_data.pdm.spatial.drivable import any_bit, is_in_layer
from clear_data.pdm.scoring.metrics.collision import no_at_fault_collision, object_boxes, overlapping_pairs
from clear_data.pdm.scoring.metrics.driving_direction import driving_direction_compliance
from clear_data.pdm.scoring.areas import ego_areas
from clear_data.pdm.scoring.footprint import CENTER, ego_footprint
from clear_data.pdm.scoring.metrics.history_comfort import history_comfort
from clear_data.pdm.scoring.metrics.lane_keeping import lane_keeping
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.scoring.metrics.traffic_light import traffic_light_compliance
from clear_data.pdm.scoring.metrics.ttc import FUTURE_STEPS, time_to_collision
from clear_data.pdm.scoring.scorer import ScoringContext, check_states

# PDMResults columns the human penalty filter may reset (all but the aggregates)
FILTERED_METRICS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")


@dataclass(frozen=True)
class ProposalMetricsV2:
    """v2 sub-scores before EP normalisation, (N,) each, with where each failure first happened."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    tlc: np.ndarray
    ttc: np.ndarray
    lk: np.ndarray
    hc: np.ndarray
    progress_raw: np.ndarray  # m along the centreline, ≥ 0
    collision_time_idx: np.ndarray  # float step, inf if none
    collision_token: np.ndarray  # str, "" if none
    ttc_time_idx: np.ndarray  # float step (≤ 31), inf if none
    off_road_time_idx: np.ndarray  # float step of the first corner off the drivable area, inf if none
    red_light_time_idx: np.ndarray  # float step of the first red-light contact, inf if none
    red_light_token: np.ndarray  # str, "" if none

    @property
    def multiplicative(self) -> np.ndarray:
        """NC·DAC·TLC·DDC in ``MultiMetricIndex`` order (values in {0, ½, 1}: the order is exact anyway)."""
        return self.nc * self.dac * self.tlc * self.ddc

    def rows(self, index) -> ProposalMetricsV2:
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)})


def proposal_metrics_v2(states, context: ScoringContext, history: np.ndarray | None = None,
                        scorer: config.ScorerConfig = config.ScorerConfig(),
                        sampling: config.Sampling = config.PROPOSAL_SAMPLING) -> ProposalMetricsV2:
    """Every v2 sub-score of simulated proposals.  states (N, T, 11), history (H, 11) or None → (N,) fields

    ``history``: the resampled logged past (``history_states``) for HC; None gives HC = 1.
    """
    states = check_states(states, sampling, "EPDMS")
    obs = context.observation
    ego = ego_footprint(states)
    coords = ego.coords  # (N, T, 5, 2)
    areas = ego_areas(context.drivable, coords, context.route_lane_ids)
    intersection = context.drivable.type_bits([config.INTERSECTION])  # (W,)
    center_in_intersection = any_bit(areas.bits[:, :, CENTER], intersection)  # (N, T): same strict test as is_in_layer
    rear_axle_in_intersection = is_in_layer(context.drivable, states[..., [config.X, config.Y]], config.INTERSECTION)
    boxes = object_boxes(obs, context.collided_track_ids)
    pairs = overlapping_pairs(ego, obs, boxes)
    collision = no_at_fault_collision(states, ego, obs, boxes, areas.multiple_lanes, areas.non_drivable, pairs)
    # TTC stops at t = T - 1 - max look-ahead, so every queried map exists (t ≤ 31 for 41 maps)
    ttc = time_to_collision(states, ego, obs, boxes, pairs, areas.multiple_lanes, areas.non_drivable,
                            rear_axle_in_intersection, stopped_speed=scorer.stopped_speed_threshold_mps,
                            interval_s=sampling.interval_s, num_eval_steps=states.shape[1] - max(FUTURE_STEPS))
    tlc = traffic_light_compliance(coords, obs)
    off_road = areas.non_drivable.any(axis=-1)
    ddc = driving_direction_compliance(coords, areas.oncoming & ~center_in_intersection, scorer.driving_direction_horizon_s,
                                       sampling.interval_s, scorer.driving_direction_compliance_threshold_m,
                                       scorer.driving_direction_violation_threshold_m)
    lk = lane_keeping(coords, center_in_intersection, context.centerline.linestring, scorer.lane_keeping_deviation_limit_m,
                      scorer.lane_keeping_horizon_window_s, sampling.interval_s)
    obj_tokens = np.append(obs.tokens.astype(str), "")
    light_tokens = np.append(obs.red_light_tokens.astype(str), "")
    return ProposalMetricsV2(
        nc=collision.nc,
        dac=np.where(off_road, 0.0, 1.0),
        ddc=ddc,
        tlc=tlc.tlc,
        ttc=ttc.ttc,
        lk=lk,
        hc=history_comfort(states, history, sampling.interval_s),
        progress_raw=ego_progress(coords, context.centerline),
        collision_time_idx=collision.time_idx,
        collision_token=obj_tokens[collision.token_idx],
        ttc_time_idx=ttc.time_idx,
        off_road_time_idx=np.where(off_road, np.argmax(areas.non_drivable, axis=-1), np.inf),
        red_light_time_idx=tlc.time_idx,
        red_light_token=light_tokens[tlc.token_idx],
    )


def ep_v2(progress_raw: np.ndarray, multiplicative: np.ndarray, reference_masked=None, threshold_m: float = 5.0) -> np.ndarray:
    """v2 EP: ``clip(raw / max(raw·M), 0, 1)`` if that max > threshold, else 1 (failures keep their EP).  (N,) → (N,)

    ``reference_masked=None`` normalises over all N proposals together (PDM-Closed's pool);
    otherwise each proposal over the batch [reference, proposal] with the reference's raw·M
    (scalar or (N,)), as the official evaluation scores every candidate.
    """
    masked = progress_raw * multiplicative
    if reference_masked is None:
        best = np.full(masked.shape, np.max(masked))
    else:
        best = np.maximum(np.asarray(reference_masked, dtype=np.float64), masked)
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = np.clip(progress_raw / best, 0.0, 1.0)
    return np.where(best > threshold_m, normalised, 1.0)


def scorer_pdm_score(metrics: ProposalMetricsV2, ep: np.ndarray, scorer: config.ScorerConfig = config.ScorerConfig()) -> np.ndarray:
    """The v2 scorer's own ``pdm_score`` (EC masked out, denominator 14): PDM-Closed ranks its proposals by it."""
    weighted = ep * scorer.progress_weight + metrics.ttc * scorer.ttc_weight  # rows summed in WeightedMetricIndex order
    weighted = weighted + metrics.lk * scorer.lane_keeping_weight
    weighted = weighted + metrics.hc * scorer.history_comfort_weight
    total = scorer.progress_weight + scorer.ttc_weight + scorer.lane_keeping_weight + scorer.history_comfort_weight
    return metrics.multiplicative * (weighted / total)


def human_zero_metrics(human: dict[str, float]) -> tuple[str, ...]:
    """Metrics the human expert itself scores exactly 0 on (0.5 does not count), in ``FILTERED_METRICS`` order."""
    return tuple(name for name in FILTERED_METRICS if human[name] == 0.0)


def apply_human_filter(values: dict[str, np.ndarray], failed_by_human: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Set every metric the human fails to 1 for all candidates (``pdm_score.py``'s human penalty filter)."""
    out = dict(values)
    for name in failed_by_human:
        out[name] = np.ones_like(values[name])
    return out


def epdms(nc, dac, ddc, tlc, ep, ttc, lk, hc, ec, scorer: config.ScorerConfig = config.ScorerConfig()) -> np.ndarray:
    """``compute_final_scores``: NC·DAC·DDC·TLC · Σ wᵢ·mᵢ / Σ wᵢ with a NaN EC and its weight set to 0.  (N,) each"""
    ec = np.asarray(ec, dtype=np.float64)
    missing = np.isnan(ec)
    w_ec = np.where(missing, 0.0, scorer.two_frame_extended_comfort_weight)
    weighted = ep * scorer.progress_weight + ttc * scorer.ttc_weight  # summed left to right like the (N, 5) row sum
    weighted = weighted + lk * scorer.lane_keeping_weight
    weighted = weighted + hc * scorer.history_comfort_weight
    weighted = weighted + np.where(missing, 0.0, ec) * w_ec
    total = scorer.progress_weight + scorer.ttc_weight + scorer.lane_keeping_weight + scorer.history_comfort_weight + w_ec
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = weighted / np.where(total == 0.0, np.nan, total)
    return nc * dac * ddc * tlc * mean
