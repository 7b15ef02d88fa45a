"""Driving direction compliance (DDC, spec §11.4): oncoming distance summed over a 1 s window."""

from __future__ import annotations

import numpy as np

from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch
from clear_data.pdm.scoring.footprint import CENTER

_LANES = 8  # NumPy's pairwise sum keeps 8 partial sums for 8 ≤ n ≤ 128 elements


def numpy_sum(columns: list[np.ndarray]) -> np.ndarray:
    """Σ of n ≤ 128 same-shape arrays in the order ``np.sum`` adds n contiguous values (its pairwise kernel).

    n < 8: left to right from 0; otherwise 8 lane sums, combined as ((0+1)+(2+3))+((4+5)+(6+7)),
    then the tail left to right. Tested against ``np.sum`` (tests/test_pdm_fastpaths.py).
    """
    n = len(columns)
    if n < _LANES:
        total = np.zeros_like(columns[0]) if n else 0.0
        for c in columns:
            total = total + c
        return total
    lanes = list(columns[:_LANES])
    full = n - n % _LANES
    for i in range(_LANES, full, _LANES):
        lanes = [lane + c for lane, c in zip(lanes, columns[i:i + _LANES])]
    total = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]))
    for c in columns[full:]:
        total = total + c
    return total


def window_sums(progress: np.ndarray, horizon: int) -> np.ndarray:
    """``progress[:, max(0, t − h) : t + 1].sum(axis=-1)`` for every t, bit for bit, full windows in one go.  (N, T) → (N, T)"""
    N, T = progress.shape
    out = np.empty((N, T))
    for t in range(min(horizon, T)):  # the shorter leading windows, as the official loop sums them
        out[:, t] = progress[:, : t + 1].sum(axis=-1)
    if T > horizon:  # column k of every full window t ≥ h is progress[:, t − h + k]
        out[:, horizon:] = numpy_sum([progress[:, k:T - horizon + k] for k in range(horizon + 1)])
    return out


def driving_direction_compliance(batch: SimulatedBatch, outside_intersections: bool = False) -> MetricResult:
    """1.0 / 0.5 / 0.0 per proposal: the worst 1 s of centre travel outside on-route lanes.

    ``outside_intersections`` (v2, multiplicative DDC): travel inside an intersection does not count.
    """
    scorer, coords = batch.scorer, batch.footprint.coords
    oncoming = batch.areas.oncoming & ~batch.center_in_intersection if outside_intersections else batch.areas.oncoming
    cx, cy = coords[:, :, CENTER, 0], coords[:, :, CENTER, 1]
    progress = np.zeros(oncoming.shape, dtype=np.float64)
    dx, dy = cx[:, 1:] - cx[:, :-1], cy[:, 1:] - cy[:, :-1]
    progress[:, 1:] = np.sqrt(dx * dx + dy * dy)  # = np.linalg.norm(d, axis=-1) bit for bit
    progress[~oncoming] = 0.0
    horizon = int(scorer.driving_direction_horizon_s / batch.sampling.interval_s)
    # summed like the official per-window np.sum, so that the float sums agree bit for bit
    worst = window_sums(progress, horizon).max(axis=-1)  # (N,)
    value = np.where(worst < scorer.driving_direction_compliance_threshold_m, 1.0,
                     np.where(worst < scorer.driving_direction_violation_threshold_m, 0.5, 0.0))
    return MetricResult(value, np.full(len(value), np.inf), per_step=progress)
