"""Driving direction compliance (DDC, spec §11.4): oncoming distance summed over a 1 s window."""

from __future__ import annotations

import numpy as np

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


def driving_direction_compliance(coords: np.ndarray, oncoming: np.ndarray, horizon_s: float = 1.0, interval_s: float = 0.1,
                                 compliance_m: float = 2.0, violation_m: float = 6.0) -> np.ndarray:
    """1.0 / 0.5 / 0.0 per proposal.  coords (N, T, 5, 2), oncoming (N, T) bool (v2 also masks intersections)"""
    cx, cy = coords[:, :, CENTER, 0], coords[:, :, CENTER, 1]
    progress = np.zeros(oncoming.shape, dtype=np.float64)
    dx, dy = cx[:, 1:] - cx[:, :-1], cy[:, 1:] - cy[:, :-1]
    progress[:, 1:] = np.sqrt(dx * dx + dy * dy)  # = np.linalg.norm(d, axis=-1) bit for bit
    progress[~oncoming] = 0.0
    horizon = int(horizon_s / interval_s)
    # summed like the official per-window np.sum, so that the float sums agree bit for bit
    worst = window_sums(progress, horizon).max(axis=-1)  # (N,)
    return np.where(worst < compliance_m, 1.0, np.where(worst < violation_m, 0.5, 0.0))
