"""PDM-Closed's internal scorers: the per-version rule that ranks its 15 simulated proposals.

v1.1 ranks by PDMS with EP normalised over the pool (spec pdm-score-v1.md §4.7, §12). v2 ranks
by the v2 ``PDMScorer``'s ``pdm_score`` with its default config and no human history
(epdms-v2.md §4, §6): NC·DAC·DDC·TLC · (5·EP + 5·TTC + 2·LK + 2·HC) / 14 with HC = 1.
The v2 terms the v1 scorer lacks (TLC, intersection-masked DDC, LK, TTC to t = 31) are
computed here from the shared metric functions; a full v2 scorer can replace this via
``register``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import shapely

from clear_data.errors import ConfigError
from clear_data.pdm import config
from clear_data.pdm.drivable import is_in_layer
from clear_data.pdm.metrics.driving_direction import driving_direction_compliance
from clear_data.pdm.metrics.ego_areas import ego_areas
from clear_data.pdm.metrics.footprint import CENTER, ego_coords
from clear_data.pdm.scorer import ScoringContext, proposal_metrics, score_proposals

ProposalScorer = Callable[[np.ndarray, ScoringContext], np.ndarray]  # (P, 41, 11), context → (P,) scores
TTC_FUTURE_STEPS_MAX = 9  # v2 evaluates TTC at t = 0 … num_poses − 9


def v1_pool_pdms(simulated: np.ndarray, context: ScoringContext) -> np.ndarray:
    """PDMS of each proposal, EP normalised over all of them (``PDMScorer.score_proposals``, v1.1)."""
    return score_proposals(simulated, context, mode="pool").pdms


def traffic_light_compliance(coords: np.ndarray, context: ScoringContext) -> np.ndarray:
    """TLC: 0 if the footprint ever intersects a red light present at that step (no initial exemption).  → (N,)"""
    obs = context.observation
    N, T = coords.shape[:2]
    tlc = np.ones(N)
    if not len(obs.red_light_tokens):
        return tlc
    footprints = shapely.polygons(coords[:, :, :CENTER])  # (N, T), ring FL RL RR FR
    for r, polygon in enumerate(obs.red_light_polygons):
        present = obs.red_light_present[:T, r]  # (T,)
        hit = shapely.intersects(footprints[:, present], polygon).any(axis=1)
        tlc[hit] = 0.0
    return tlc


def beyond_line(points: np.ndarray, line: shapely.LineString, limit: float, margin: float = 1e-9) -> np.ndarray:
    """``Point.distance(line) > limit`` for many points, exact.  (..., 2) → (...) bool

    The distance to the nearest vertex ``d_v`` brackets the line distance d:
    sqrt(d_v² − h²) ≤ d ≤ d_v with h half the longest segment. Only points whose bracket
    straddles the limit (within ``margin``) are settled by shapely itself.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    flat = points.reshape(-1, 2)
    vertices = shapely.get_coordinates(line)
    half = 0.5 * float(np.max(np.hypot(*np.diff(vertices, axis=0).T))) if len(vertices) > 1 else 0.0
    d_vertex, _ = cKDTree(vertices).query(flat)  # (M,)
    lower = np.sqrt(np.maximum(d_vertex * d_vertex - half * half, 0.0))
    out = lower > limit + margin
    unsure = ~out & (d_vertex > limit - margin)
    if unsure.any():
        out[unsure] = shapely.distance(shapely.points(flat[unsure]), line) > limit
    return out.reshape(points.shape[:-1])


def lane_keeping(coords: np.ndarray, in_intersection: np.ndarray, context: ScoringContext, scorer: config.ScorerConfig,
                 interval_s: float) -> np.ndarray:
    """LK: 0 after ``window`` consecutive non-intersection steps with the centre > limit from the centreline.  → (N,)"""
    required = int(np.ceil(scorer.lane_keeping_horizon_window_s / interval_s))
    exceeds = beyond_line(coords[:, :, CENTER], context.centerline.linestring, scorer.lane_keeping_deviation_limit_m)  # (N, T)
    N, T = exceeds.shape
    count = np.zeros(N, dtype=np.int64)
    failed = np.zeros(N, dtype=bool)
    for t in range(T):  # a counter per proposal; intersection steps neither count nor reset
        step = ~in_intersection[:, t]
        count = np.where(step, np.where(exceeds[:, t], count + 1, 0), count)
        failed |= count >= required
    return np.where(failed, 0.0, 1.0)


def v2_pool_pdm_score(simulated: np.ndarray, context: ScoringContext, scorer: config.ScorerConfig = config.ScorerConfig(),
                      sampling: config.Sampling = config.PROPOSAL_SAMPLING) -> np.ndarray:
    """The v2 scorer's ``pdm_score`` over a pool without human history (EC masked, HC = 1).  (N, 41, 11) → (N,)"""
    states = np.asarray(simulated, dtype=np.float64)
    full = proposal_metrics(states, context, scorer, sampling)  # NC, DAC, raw progress: unchanged in v2
    # TTC to t = 31: a token's verdict is its first (t, f) event, so the v1 run over t ≤ 40 has a
    # violation at t ≤ 31 exactly when the v2 run has one
    ttc = np.where(full.ttc_time_idx <= sampling.num_poses - TTC_FUTURE_STEPS_MAX, 0.0, 1.0)
    coords = ego_coords(states)  # (N, T, 5, 2)
    areas = ego_areas(context.drivable, coords, context.route_lane_ids)
    center_in_intersection = is_in_layer(context.drivable, coords[:, :, CENTER], config.INTERSECTION)  # (N, T)
    ddc = driving_direction_compliance(coords, areas.oncoming & ~center_in_intersection, scorer.driving_direction_horizon_s,
                                       sampling.interval_s, scorer.driving_direction_compliance_threshold_m,
                                       scorer.driving_direction_violation_threshold_m)
    tlc = traffic_light_compliance(coords, context)
    lk = lane_keeping(coords, center_in_intersection, context, scorer, sampling.interval_s)
    hc = np.ones(len(states))
    multiplicative = full.nc * full.dac * tlc * ddc  # rows NO_COLLISION, DRIVABLE_AREA, TRAFFIC_LIGHT, DRIVING_DIRECTION
    masked = full.progress_raw * multiplicative
    if np.max(masked) > scorer.progress_distance_threshold_m:
        ep = np.clip(full.progress_raw / np.max(masked), 0.0, 1.0)
    else:
        ep = np.ones(len(states))
    weighted = ep * scorer.progress_weight + ttc * scorer.ttc_weight
    weighted = weighted + lk * scorer.lane_keeping_weight
    weighted = weighted + hc * scorer.history_comfort_weight
    weighted = weighted / (scorer.progress_weight + scorer.ttc_weight + scorer.lane_keeping_weight + scorer.history_comfort_weight)
    return multiplicative * weighted


_SCORERS: dict[str, ProposalScorer] = {"navsim_v1": v1_pool_pdms, "navsim_v2": v2_pool_pdm_score}


def register(version: str, scorer: ProposalScorer) -> None:
    """Make ``scorer`` PDM-Closed's internal scorer for ``PdmConfig.version == version``."""
    _SCORERS[version] = scorer


def scorer_for(pdm_config: config.PdmConfig) -> ProposalScorer:
    try:
        return _SCORERS[pdm_config.version]
    except KeyError:
        raise ConfigError(f"PDM-Closed: no internal scorer for version {pdm_config.version!r} (have {sorted(_SCORERS)})") from None
