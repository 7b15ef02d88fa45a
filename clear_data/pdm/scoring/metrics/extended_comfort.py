"""Two-frame extended comfort (EC, epdms-v2.md §5.1): does a plan agree with the previous frame's plan?

The simulated states of a scene and of the preceding scene (Δτ ≈ 0.5 s earlier) overlap in
absolute time for 41 − k steps, k = round(Δτ / 0.1). EC compares four smoothed signals over that
overlap by their RMS difference. Note the yaw acceleration uses polynomial order 2 here (HC: 3).
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ConfigError, ShapeError
from clear_data.pdm.config import AX, AY, HEADING, STATE_SIZE
from clear_data.pdm.scoring.metrics.history_comfort import jerk, smoothed_acceleration, time_step, yaw_derivative

ACCELERATION_RMS = 0.7  # m/s²
JERK_RMS = 0.5  # m/s³
YAW_RATE_RMS = 0.1  # rad/s
YAW_ACCELERATION_RMS = 0.1  # rad/s²
MAX_FRAME_GAP_S = 0.55  # adjacency of two scenes (infer_start_adjacent_mapping)


def overlap_steps(dt_s: float, interval_s: float = 0.1) -> int:
    """k = round(Δτ / interval) for scene start times Δτ apart, 0 < Δτ < 0.55 s."""
    if not 0.0 < dt_s < MAX_FRAME_GAP_S:
        raise ConfigError(f"extended comfort: frames {dt_s!r} s apart, need 0 < Δτ < {MAX_FRAME_GAP_S}")
    return int(round(dt_s / interval_s))


def _features(states: np.ndarray, dx: float) -> tuple[np.ndarray, ...]:
    """acceleration, jerk, yaw rate, yaw acceleration (``extract_features``).  (N, T, 11) → 4 × (N, T)"""
    magnitude = np.hypot(states[..., AX], states[..., AY])
    heading = states[..., HEADING]
    return (smoothed_acceleration(magnitude), jerk(magnitude, dx), yaw_derivative(heading, dx, 1, 2),
            yaw_derivative(heading, dx, 2, 2))


def _rms(values: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(values ** 2, axis=1))


def extended_comfort(states_now: np.ndarray, states_prev: np.ndarray, dt_s: float, interval_s: float = 0.1) -> np.ndarray:
    """EC of each candidate against the same candidate of the previous frame.  (N, T, 11) × 2 → (N,)

    ``dt_s``: start time of this scene minus that of the previous one (``time_us · 1e-6`` each,
    subtracted, as the official script does). Rows with non-finite states in either frame (a
    candidate the previous frame lacks) give NaN.
    """
    now = np.asarray(states_now, dtype=np.float64)
    prev = np.asarray(states_prev, dtype=np.float64)
    if now.ndim != 3 or now.shape[2] != STATE_SIZE or prev.shape != now.shape:
        raise ShapeError(f"extended_comfort: need two equal (N, T, {STATE_SIZE}) arrays, got {now.shape} and {prev.shape}")
    k = overlap_steps(dt_s, interval_s)
    valid = np.isfinite(now).all(axis=(1, 2)) & np.isfinite(prev).all(axis=(1, 2))  # (N,)
    a = np.where(valid[:, None, None], now, 0.0)[:, : now.shape[1] - k]  # (N, T - k, 11) now, aligned in time
    b = np.where(valid[:, None, None], prev, 0.0)[:, k:]  # with the previous frame's later states
    dx = time_step(np.arange(a.shape[1]) * interval_s)
    limits = (ACCELERATION_RMS, JERK_RMS, YAW_RATE_RMS, YAW_ACCELERATION_RMS)
    ok = np.ones(len(now), dtype=bool)
    for fa, fb, limit in zip(_features(a, dx), _features(b, dx), limits):
        ok &= _rms(fa - fb) <= limit
    return np.where(valid, ok.astype(np.float64), np.nan)
