"""The simulated batch every sub-score reads: states, footprint, ego areas, object boxes, overlaps.

The official ``PDMScorer`` builds these once per call (``_ego_coords``, ``_ego_areas``, the
occupancy maps) and then runs each metric over them. Here they are one frozen record, built
once per scored batch; each sub-score is a pure function of it (``metrics/``) returning a
:class:`MetricResult`, so a metric version is only a list of sub-scores and a rule to combine them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import ego_center_pose
from clear_data.pdm import config
from clear_data.pdm.records import Observation
from clear_data.pdm.scoring.areas import EgoAreas, ego_areas
from clear_data.pdm.scoring.boxes import ObjectBoxes, object_boxes, overlapping_pairs
from clear_data.pdm.scoring.footprint import CENTER, EgoFootprint, ego_footprint
from clear_data.pdm.spatial.drivable import DrivableIndex, any_bit, index_drivable_map, is_in_layer
from clear_data.pdm.spatial.path import PDMPath


@dataclass(frozen=True)
class ScoringContext:
    """The metric-cache pieces one scene's proposals are scored against (build once per scene)."""

    observation: Observation
    drivable: DrivableIndex
    centerline: PDMPath
    route_lane_ids: tuple[str, ...]
    collided_track_ids: tuple[str, ...] = ()  # ignored by NC and TTC from the start (PDM-Closed's own observation)


def scoring_context(cache, index: DrivableIndex | None = None) -> ScoringContext:
    """The context of a metric cache (either version); pass ``index`` to reuse a drivable index already built."""
    if index is None:
        index = index_drivable_map(cache.drivable, ego_center_pose(cache.ego.rear_axle)[:2])
    return ScoringContext(cache.observation, index, PDMPath.from_poses(cache.centerline), cache.route_lane_ids)


@dataclass(frozen=True)
class MetricResult:
    """One sub-score of N proposals and where each first failed."""

    value: np.ndarray  # (N,) float
    step: np.ndarray  # (N,) float 0.1 s step of the first failure, inf if none
    token: np.ndarray | None = None  # (N,) str object responsible ("" if none), where the metric names one
    per_step: np.ndarray | None = None  # (N, T) the per-step operand, where a label rule needs it (DDC: oncoming m)

    def rows(self, index) -> MetricResult:
        return MetricResult(self.value[index], self.step[index], None if self.token is None else self.token[index],
                            None if self.per_step is None else self.per_step[index])


def never_failed(value: np.ndarray) -> MetricResult:
    return MetricResult(np.asarray(value, dtype=np.float64), np.full(len(value), np.inf))


@dataclass(frozen=True)
class SimulatedBatch:
    """N simulated proposals with everything their sub-scores share.  states (N, T, 11)"""

    states: np.ndarray
    context: ScoringContext
    footprint: EgoFootprint  # (N, T, 5, 2) corners and centre
    areas: EgoAreas  # (N, T) flags and the (N, T, 5, W) polygon bits
    boxes: ObjectBoxes  # observation boxes, red lights and initially collided tracks masked
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray]  # (n, t, a) ego box at t meets object a at t
    scorer: config.ScorerConfig
    sampling: config.Sampling
    history: np.ndarray | None = None  # (H, 11) logged past for HC; None gives HC = 1

    @property
    def num_proposals(self) -> int:
        return self.states.shape[0]

    @cached_property
    def rear_axle_in_intersection(self) -> np.ndarray:
        """(N, T) rear axle strictly inside an intersection polygon (TTC's ``is_in_layer``)."""
        return is_in_layer(self.context.drivable, self.states[..., [config.X, config.Y]], config.INTERSECTION)

    @cached_property
    def center_in_intersection(self) -> np.ndarray:
        """(N, T) footprint centre in an intersection (v2 DDC and LK), from the bits already computed."""
        return any_bit(self.areas.bits[:, :, CENTER], self.context.drivable.type_bits([config.INTERSECTION]))


def check_states(states, sampling: config.Sampling) -> np.ndarray:
    """Simulated states as float64 (N, T, 11), refused with the offending proposals if misshapen or non-finite."""
    states = np.asarray(states, dtype=np.float64)
    expected = (sampling.num_poses + 1, config.STATE_SIZE)
    if states.ndim != 3 or states.shape[1:] != expected:
        raise ShapeError(f"scoring: states must be (N, {expected[0]}, {expected[1]}), got {states.shape}")
    if not np.isfinite(states).all():
        bad = np.unique(np.nonzero(~np.isfinite(states))[0])
        raise ShapeError(f"scoring: non-finite states in proposals {bad[:20].tolist()}")
    return states


def build_batch(states, context: ScoringContext, scorer: config.ScorerConfig = config.ScorerConfig(),
                sampling: config.Sampling = config.PROPOSAL_SAMPLING, history: np.ndarray | None = None) -> SimulatedBatch:
    """Footprints, ego areas and the NC overlaps of simulated proposals (N, T, 11), once."""
    states = check_states(states, sampling)
    footprint = ego_footprint(states)
    areas = ego_areas(context.drivable, footprint.coords, context.route_lane_ids)
    boxes = object_boxes(context.observation, context.collided_track_ids)
    pairs = overlapping_pairs(footprint, context.observation, boxes)
    return SimulatedBatch(states, context, footprint, areas, boxes, pairs, scorer, sampling, history)
