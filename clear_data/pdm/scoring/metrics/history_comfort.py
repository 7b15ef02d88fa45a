"""History comfort (HC, epdms-v2.md §4.6, §5): v2 comfort on the logged past followed by the simulation.

The v2 checks differ from v1's: accelerations are smoothed over 8 steps and jerks over 15,
and the longitudinal / lateral terms use the acceleration of the box *centre* (rigid-body shift
by 1.461 m: ``ax + d·ω² + d·α``). The past (t0 − 1.5 s … t0, 4 logged states) is resampled at
0.1 s with its last sample dropped and put in front of every proposal on a time axis that
ignores the real gap to t0 — a proposal can fail HC only through the logged past.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import EGO_REAR_AXLE_TO_CENTER
from clear_data.pdm.config import ANGULAR_ACCEL, ANGULAR_VEL, AX, AY, HEADING, STATE_SIZE
from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch, never_failed
from clear_data.pdm.scoring.metrics.comfort import (
    MAX_ABS_LAT_ACCEL,
    MAX_ABS_LON_JERK,
    MAX_ABS_MAG_JERK,
    MAX_ABS_YAW_ACCEL,
    MAX_ABS_YAW_RATE,
    MAX_LON_ACCEL,
    MIN_LON_ACCEL,
    phase_unwrap,
    savgol_operator,
)
from clear_data.pdm.simulation.trajectory import sample_poses

ACCELERATION_WINDOW = 8  # v2 (v1: 41 for the accelerations themselves)
JERK_WINDOW = 15  # v2 (v1: 41)
YAW_WINDOW = 5  # the yaw terms' window argument never reaches the filter upstream


def savgol(signal: np.ndarray, window: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """SciPy ``savgol_filter(signal, min(window, T), …, axis=-1)`` as one matrix product.  (..., T) → (..., T)"""
    n = signal.shape[-1]
    return signal @ savgol_operator(n, min(window, n), polyorder, deriv, delta)


def smoothed_acceleration(signal: np.ndarray) -> np.ndarray:
    """``_extract_ego_acceleration``: Savitzky-Golay (8, 2), rounded to 8 decimals."""
    return np.round(savgol(signal, ACCELERATION_WINDOW, 2), decimals=8)


def time_step(time_s: np.ndarray) -> float:
    """``_approximate_derivatives``' Δ: the mean spacing of a strictly increasing time axis."""
    dx = np.diff(time_s)
    if not (dx > 0).all():
        raise ShapeError("comfort: time axis must increase strictly")
    return float(dx.mean())


def jerk(acceleration: np.ndarray, dx: float) -> np.ndarray:
    """``_extract_ego_jerk``: first derivative (15, 2) of the smoothed acceleration, rounded."""
    return np.round(savgol(smoothed_acceleration(acceleration), JERK_WINDOW, 2, 1, dx), decimals=8)


def yaw_derivative(heading: np.ndarray, dx: float, deriv: int, polyorder: int) -> np.ndarray:
    """``_extract_ego_yaw_rate``: derivative (5, polyorder) of the phase-unwrapped heading, rounded."""
    return np.round(savgol(phase_unwrap(heading), YAW_WINDOW, polyorder, deriv, dx), decimals=8)


def center_acceleration_x(states: np.ndarray) -> np.ndarray:
    """Longitudinal acceleration of the box centre (``get_acceleration_shifted`` with d = (1.461, 0)).  (..., 11) → (...)"""
    d = EGO_REAR_AXLE_TO_CENTER
    return states[..., AX] + d * states[..., ANGULAR_VEL] ** 2 + d * states[..., ANGULAR_ACCEL]


def _within(values: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.all((values > low) & (values < high), axis=-1)


def comfort_checks_v2(states: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """The six v2 ``ego_is_comfortable`` checks.  states (N, T, 11), time_s (T,) → (N, 6) bool"""
    dx = time_step(time_s)
    ax_center = center_acceleration_x(states)  # (N, T)
    ay_center = states[..., AY]  # the lateral shift term is 0·ω² + 0·α
    magnitude = np.hypot(states[..., AX], states[..., AY])  # rear axle
    heading = states[..., HEADING]
    return np.stack([
        _within(smoothed_acceleration(ax_center), MIN_LON_ACCEL, MAX_LON_ACCEL),
        _within(smoothed_acceleration(ay_center), -MAX_ABS_LAT_ACCEL, MAX_ABS_LAT_ACCEL),
        _within(jerk(magnitude, dx), -MAX_ABS_MAG_JERK, MAX_ABS_MAG_JERK),
        _within(jerk(ax_center, dx), -MAX_ABS_LON_JERK, MAX_ABS_LON_JERK),
        _within(yaw_derivative(heading, dx, 2, 3), -MAX_ABS_YAW_ACCEL, MAX_ABS_YAW_ACCEL),
        _within(yaw_derivative(heading, dx, 1, 2), -MAX_ABS_YAW_RATE, MAX_ABS_YAW_RATE),
    ], axis=-1)


def history_states(past_time_us: np.ndarray, past_states: np.ndarray, interval_s: float = 0.1) -> np.ndarray:
    """The logged past resampled as ``_calculate_history_comfort`` does.  (K,) µs, (K, 11) → (H, 11)

    ``arange(start, end, 0.1 s)`` (end exclusive, int64 µs), clipped, last sample dropped:
    14 states for a span of exactly 1.5 s, 15 if the span is a little longer.
    """
    past_time_us = np.asarray(past_time_us, dtype=np.int64)
    past_states = np.asarray(past_states, dtype=np.float64)
    if past_states.shape != (len(past_time_us), STATE_SIZE) or len(past_time_us) < 2:
        raise ShapeError(f"history_states: need ≥ 2 past states (K, {STATE_SIZE}), got {past_states.shape}")
    start, end = int(past_time_us[0]), int(past_time_us[-1])
    sample_us = np.clip(np.arange(start, end, int(interval_s * 1e6), dtype=np.int64), start, end)[:-1]
    if not len(sample_us):
        raise ShapeError(f"history_states: past span {end - start} µs gives no history sample")
    return sample_poses(past_time_us, past_states[None], sample_us)[0]


def history_comfort(batch: SimulatedBatch) -> MetricResult:
    """HC per proposal: 1.0 if ``[history; states]`` passes all six v2 checks.  history (H, 11), states (N, T, 11)

    No history (PDM-Closed's scorer, the human-filter run) gives 1 for every proposal.
    """
    states, history, N = batch.states, batch.history, batch.num_proposals
    if history is None:
        return never_failed(np.ones(N))
    padded = np.concatenate([np.broadcast_to(history, (N,) + history.shape), states], axis=1)  # (N, H + T, 11)
    time_s = np.arange(padded.shape[1]).astype(np.float64) * batch.sampling.interval_s
    return never_failed(np.all(comfort_checks_v2(padded, time_s), axis=-1).astype(np.float64))
