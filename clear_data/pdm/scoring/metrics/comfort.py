"""Comfort (spec §11.3): six Savitzky-Golay bounds on the simulated states, all proposals at once.

Windows, rounding and bounds follow ``pdm_comfort_metrics.py``: 41 for accelerations, 8 then 41
for jerks, 5 for the yaw terms (their window argument is ignored upstream).

SciPy's ``savgol_filter`` (``mode="interp"``) is linear in the signal, so each filter is applied
as one (T, T) matrix built by filtering the identity with SciPy itself. That is ~30× faster
for a pool than SciPy's per-call edge fits and differs from it only in the last bits of the
sums, which the 8-decimal rounding that follows every stage absorbs.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.signal import savgol_filter

from clear_data.pdm.config import AX, AY, HEADING
from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch, never_failed

MAX_ABS_MAG_JERK = 8.37
MAX_ABS_LAT_ACCEL = 4.89
MAX_LON_ACCEL = 2.40
MIN_LON_ACCEL = -4.05
MAX_ABS_YAW_ACCEL = 1.93
MAX_ABS_LON_JERK = 4.13
MAX_ABS_YAW_RATE = 0.95
CHECKS = ("lon_acceleration", "lat_acceleration", "jerk", "lon_jerk", "yaw_acceleration", "yaw_rate")


@functools.lru_cache(maxsize=32)
def savgol_operator(n: int, window: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """(n, n) M with ``savgol_filter(y, …, axis=-1) == y @ M`` (mode "interp")."""
    op = savgol_filter(np.eye(n), window_length=window, polyorder=polyorder, deriv=deriv, delta=delta, axis=-1)
    op.setflags(write=False)
    return op


def _smoothed_acceleration(signal: np.ndarray, window: int) -> np.ndarray:
    return np.round(signal @ savgol_operator(signal.shape[-1], min(window, signal.shape[-1]), 2), decimals=8)


def _derivative(y: np.ndarray, time_s: np.ndarray, deriv: int, polyorder: int, window: int) -> np.ndarray:
    window = min(window, len(time_s))
    dx = float(np.diff(time_s, axis=-1).mean())
    return y @ savgol_operator(y.shape[-1], window, polyorder, deriv, dx)


def phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """``h − 2π·cumsum(round(diff(h) / 2π))`` along the last axis."""
    two_pi = 2.0 * np.pi
    adjustments = np.zeros_like(headings)
    adjustments[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / two_pi), axis=-1)
    return headings - two_pi * adjustments


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks(states: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """(N, 6) bool in ``CHECKS`` order.  states (N, T, 11), time_s (T,) strictly increasing"""
    n_time = states.shape[1]
    ax, ay = states[..., AX], states[..., AY]
    lon_acc = _smoothed_acceleration(ax, n_time)
    lat_acc = _smoothed_acceleration(ay, n_time)
    jerk = np.round(_derivative(_smoothed_acceleration(np.hypot(ax, ay), 8), time_s, 1, 2, n_time), decimals=8)
    lon_jerk = np.round(_derivative(_smoothed_acceleration(ax, 8), time_s, 1, 2, n_time), decimals=8)
    heading = phase_unwrap(states[..., HEADING])
    yaw_accel = np.round(_derivative(heading, time_s, 2, 3, 5), decimals=8)
    yaw_rate = np.round(_derivative(heading, time_s, 1, 2, 5), decimals=8)
    return np.stack([
        _within(lon_acc, MIN_LON_ACCEL, MAX_LON_ACCEL),
        _within(lat_acc, -MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
        _within(jerk, -MAX_ABS_MAG_JERK, MAX_ABS_MAG_JERK),
        _within(lon_jerk, -MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
        _within(yaw_accel, -MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
        _within(yaw_rate, -MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
    ], axis=-1)


def comfort(batch: SimulatedBatch) -> MetricResult:
    """1.0 if all six checks pass over the simulated horizon, else 0.0."""
    time_s = np.arange(0, batch.states.shape[1]).astype(np.float64) * batch.sampling.interval_s
    return never_failed(np.all(comfort_checks(batch.states, time_s), axis=-1).astype(np.float64))
