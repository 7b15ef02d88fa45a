"""Driving direction compliance (DDC, spec §11.4): oncoming distance summed over a 1 s window."""

from __future__ import annotations

import numpy as np

from clear_data.pdm.metrics.footprint import CENTER


def driving_direction_compliance(coords: np.ndarray, oncoming: np.ndarray, horizon_s: float = 1.0, interval_s: float = 0.1,
                                 compliance_m: float = 2.0, violation_m: float = 6.0) -> np.ndarray:
    """1.0 / 0.5 / 0.0 per proposal.  coords (N, T, 5, 2), oncoming (N, T) bool (v2 also masks intersections)"""
    center = coords[:, :, CENTER]
    progress = np.zeros(oncoming.shape, dtype=np.float64)
    d = center[:, 1:] - center[:, :-1]
    progress[:, 1:] = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])  # = np.linalg.norm(d, axis=-1) bit for bit
    progress[~oncoming] = 0.0
    horizon = int(horizon_s / interval_s)
    # one contiguous slice per t, summed like the official code so that the float sums agree bit for bit
    window = np.stack([progress[:, max(0, t - horizon):t + 1].sum(axis=-1) for t in range(progress.shape[1])], axis=-1)
    worst = window.max(axis=-1)  # (N,)
    return np.where(worst < compliance_m, 1.0, np.where(worst < violation_m, 0.5, 0.0))
