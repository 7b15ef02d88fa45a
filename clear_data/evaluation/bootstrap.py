"""Confidence intervals by log: NAVSIM scenes of one log overlap in time and share its traffic, so they are not
independent draws; the unit of resampling is the log.

A replicate draws as many logs as there are, with replacement, and takes the mean over every scene
of the drawn logs (NaN scenes skipped) — the statistic the report states, on a resampled test set.
Several rows resampled with the same draws give paired replicates: the interval of a difference of
two rows is the percentile interval of the differences of their replicates.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ShapeError


def log_draws(logs: np.ndarray, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(codes (M,) of each scene's log in 0..L-1, draws (samples, L) of log codes) for ``logs`` (M,)."""
    names, codes = np.unique(np.asarray(logs, dtype=str), return_inverse=True)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(samples, len(names)))
    return codes, draws


def replicates(values: np.ndarray, codes: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """(samples,) mean of ``values`` (M,) over the scenes of each replicate's drawn logs, NaN skipped."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape != codes.shape:
        raise ShapeError(f"bootstrap: {values.shape} values for {codes.shape} scenes")
    finite = np.isfinite(values)
    logs = int(codes.max()) + 1 if len(codes) else 0
    sums = np.bincount(codes[finite], weights=values[finite], minlength=logs)  # (L,)
    counts = np.bincount(codes[finite], minlength=logs).astype(np.float64)  # (L,)
    total = counts[draws].sum(axis=1)  # (samples,)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, sums[draws].sum(axis=1) / total, np.nan)


def interval(samples: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates (NaN replicates dropped)."""
    samples = np.asarray(samples, dtype=np.float64)
    samples = samples[np.isfinite(samples)]
    if not len(samples):
        return float("nan"), float("nan")
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(samples, [tail, 100 - tail])
    return float(lo), float(hi)
