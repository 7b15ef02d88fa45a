"""Seeded unicycle rollouts shaped like NAVSIM expert futures, for benchmarks and tests.

Real expert futures come from ingest; these stand in where volume matters more than realism
(vocabulary timings on 100k trajectories, PCA and loader tests). Each trajectory starts at the
ego origin with a sampled speed, a constant acceleration (speed clamped at 0, so some stop) and one
yaw behaviour: keep straight, follow a gentle road curve, turn at an intersection after a delay,
change lane with a sine yaw-rate pulse, or (rarely) make a U-turn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ShapeError

# Behaviour mix (probabilities) and their driving command index (NAVSIM one-hot: left, straight, right, unknown).
_MODES = ("straight", "curve", "turn", "lane_change", "u_turn")
_MODE_P = (0.45, 0.2, 0.18, 0.15, 0.02)


@dataclass(frozen=True)
class KinematicSample:
    """poses (N, T, 3) ego frame, headings in [-π, π); speed0, accel0 (N,); command (N, 4) one-hot."""

    poses: np.ndarray
    speed0: np.ndarray
    accel0: np.ndarray
    command: np.ndarray


def sample_trajectories(n: int, seed: int, num_poses: int = 8, dt_s: float = 0.5, substeps: int = 10) -> KinematicSample:
    """Draw ``n`` rollouts; the same (n, seed) always gives the same bits."""
    if n < 0 or num_poses < 1 or substeps < 1:
        raise ShapeError(f"kinematic: need n >= 0, num_poses >= 1, substeps >= 1, got {n}, {num_poses}, {substeps}")
    rng = np.random.default_rng(seed)
    mode = rng.choice(len(_MODES), size=n, p=_MODE_P)  # (N,)
    sign = rng.choice([-1.0, 1.0], size=n)  # (N,) left (+) or right (-)
    speed0 = np.where(rng.random(n) < 0.08, 0.0, rng.uniform(0.5, 20.0, n))  # (N,)
    accel = np.clip(rng.normal(0.0, 1.2, n), -4.0, 2.5)  # (N,)
    accel = np.where(rng.random(n) < 0.12, -rng.uniform(2.0, 5.0, n), accel)
    # turns and U-turns happen at low speed
    slow = (mode == _MODES.index("turn")) | (mode == _MODES.index("u_turn"))
    speed0 = np.where(slow, np.minimum(speed0, rng.uniform(3.0, 9.0, n)), speed0)
    accel = np.where(slow, np.abs(accel) * 0.3, accel)

    curvature = np.where(mode == _MODES.index("curve"), sign / rng.uniform(50.0, 300.0, n), rng.normal(0.0, 1e-3, n))
    turn_k = np.select([mode == _MODES.index("turn"), mode == _MODES.index("u_turn")],
                       [sign / rng.uniform(8.0, 25.0, n), sign / rng.uniform(5.0, 8.0, n)], 0.0)  # (N,)
    turn_t0 = np.where(mode == _MODES.index("u_turn"), 0.0, rng.uniform(0.0, 2.0, n))  # (N,) s
    lc = mode == _MODES.index("lane_change")
    lc_t0 = rng.uniform(0.0, 1.0, n)
    lc_dur = rng.uniform(2.5, 4.0, n)
    lc_amp = sign * 2.0 * np.pi * 3.5 / (np.maximum(speed0, 3.0) * lc_dur**2)  # (N,) rad/s peak yaw rate

    h = dt_s / substeps
    x = np.zeros(n)
    y = np.zeros(n)
    heading = np.zeros(n)
    v = speed0.copy()
    out = np.empty((n, num_poses, 3))
    for step in range(num_poses * substeps):  # loop over time, vectorised over trajectories
        t = step * h
        tau = (t - lc_t0) / lc_dur
        pulse = np.where(lc & (tau >= 0.0) & (tau < 1.0), lc_amp * np.sin(2.0 * np.pi * tau), 0.0)
        yaw_rate = v * (curvature + np.where(t >= turn_t0, turn_k, 0.0)) + pulse
        v_next = np.maximum(v + accel * h, 0.0)
        v_mid = 0.5 * (v + v_next)
        heading_mid = heading + 0.5 * h * yaw_rate
        x = x + h * v_mid * np.cos(heading_mid)
        y = y + h * v_mid * np.sin(heading_mid)
        heading = heading + h * yaw_rate * (v_mid > 0)
        v = v_next
        if (step + 1) % substeps == 0:
            out[:, (step + 1) // substeps - 1] = np.stack([x, y, (heading + np.pi) % (2.0 * np.pi) - np.pi], axis=-1)

    command = np.zeros((n, 4), dtype=np.int64)
    turning = (mode == _MODES.index("turn")) | (mode == _MODES.index("u_turn"))
    column = np.where(turning, np.where(sign > 0, 0, 2), 1)
    command[np.arange(n), column] = 1
    return KinematicSample(out, speed0, accel, command)
