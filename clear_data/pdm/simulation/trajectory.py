"""Candidate poses → the 41 reference states the PDM simulator tracks (spec pdm-score-v1.md §7).

NAVSIM routes every pose through nuPlan objects: timestamps through float seconds with ``int()``
truncation, poses through 3×3 homogeneous matrices, samples through SciPy ``interp1d``. The
functions below redo those float operations in the same order, batched over candidates; the
cached PDM-Closed trajectory comes out bit-identical to the official ``pdm_states_41``.

Not reproduced: each ``EgoState.rear_axle`` read goes rear axle → centre → rear axle
(``fl(fl(x + d) − d)``, d = 1.461·cos ψ). That is the identity unless ``x + d`` rounds to a tie
(about 2e-6 of coordinates, then 1 ulp ≈ 1e-10 m), the same size and rarity as the ulp
differences between our libm trig and the SVML trig of the reference runs.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import principal_value, relative_to_absolute
from clear_data.pdm.config import (
    AX,
    AY,
    CANDIDATE_SAMPLING,
    HEADING,
    PROPOSAL_SAMPLING,
    STATE_SIZE,
    STEERING,
    VX,
    VY,
    Sampling,
    X,
    Y,
)
from clear_data.pdm.records import EgoState

DYNAMIC_COLUMNS = [VX, VY, AX, AY, STEERING]  # interpolated linearly with x and y


def knot_times_us(t0_us: int, sampling: Sampling = CANDIDATE_SAMPLING) -> np.ndarray:
    """Knot timestamps of a candidate: t0, then its ``num_poses`` pose times.  → (num_poses + 1,) int64

    nuPlan ``_get_fixed_timesteps``: ``arange(0, horizon, interval) + interval + t0_s``, then
    ``int(t · 1e6)``, which can land 1 µs early.
    """
    times_s = np.arange(0.0, sampling.horizon_s, sampling.interval_s) + sampling.interval_s
    times_s += t0_us * 1e-6
    return np.concatenate([[np.int64(t0_us)], np.trunc(times_s * 1e6).astype(np.int64)])


def sample_times_us(t0_us: int, sampling: Sampling = PROPOSAL_SAMPLING) -> np.ndarray:
    """The ``num_poses + 1`` instants of ``get_trajectory_as_array``, before clipping.  → (S,) int64"""
    times_s = np.arange(0.0, sampling.horizon_s + sampling.interval_s, sampling.interval_s)
    times_s += t0_us * 1e-6
    return np.trunc(times_s * 1e6).astype(np.int64)


def ego_state_array(ego: EgoState) -> np.ndarray:
    """``ego_state_to_state_array`` of the initial state: steering and angular rates are 0.  → (11,)"""
    state = np.zeros(STATE_SIZE, dtype=np.float64)
    state[[X, Y, HEADING]] = ego.rear_axle
    state[[VX, VY]] = ego.velocity
    state[[AX, AY]] = ego.acceleration
    return state


def _interpolate(knot_t: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """SciPy ``interp1d`` (linear) along axis 0, bit for bit.  (K, ...), (S,) → (S, ...)

    ``slope·(t − t_lo) + y_lo`` on the left-searchsorted segment, indices clipped to [1, K-1].
    """
    hi = np.clip(np.searchsorted(knot_t, t.astype(np.float64)), 1, len(knot_t) - 1)  # (S,)
    lo = hi - 1
    shape = (len(t),) + (1,) * (values.ndim - 1)
    dt_knot = (knot_t[hi] - knot_t[lo]).astype(np.float64).reshape(shape)
    dt_sample = (t.astype(np.float64) - knot_t[lo].astype(np.float64)).reshape(shape)
    y_lo = values[lo]
    return (values[hi] - y_lo) / dt_knot * dt_sample + y_lo


def _sample_pose_rows(knot_t: np.ndarray, knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x, y, heading of the samples, pose-major.  knots (N, K, ≥3), t (S,) clipped → (3, S, N)"""
    out = np.empty((3, len(t), knots.shape[0]), dtype=np.float64)
    # knot-major (K, N) layout: the gathers along knots become row copies
    out[0] = _interpolate(knot_t, np.ascontiguousarray(knots[:, :, X].T), t)
    out[1] = _interpolate(knot_t, np.ascontiguousarray(knots[:, :, Y].T), t)
    heading = np.ascontiguousarray(np.unwrap(knots[:, :, HEADING], axis=1).T)  # (K, N)
    out[2] = principal_value(_interpolate(knot_t, heading, t))
    return out


def _checked_knots(knot_time_us, knot_states) -> tuple[np.ndarray, np.ndarray]:
    knot_t = np.asarray(knot_time_us, dtype=np.int64)
    knots = np.asarray(knot_states, dtype=np.float64)
    if knots.ndim != 3 or knots.shape[2] not in (3, STATE_SIZE) or knots.shape[1] != len(knot_t) or len(knot_t) < 2:
        raise ShapeError(f"sample_poses: knot_states must be (N, {len(knot_t)}, 3 or 11) for ≥ 2 knots, got {knots.shape}")
    if np.any(np.diff(knot_t) <= 0):
        raise ShapeError(f"sample_poses: knot times must increase strictly, got {knot_t.tolist()}")
    return knot_t, knots


def sample_poses(knot_time_us: np.ndarray, knot_states: np.ndarray, sample_time_us: np.ndarray) -> np.ndarray:
    """Sample an ``InterpolatedTrajectory`` and read it back as state arrays.  → (N, S, 11)

    knot_time_us: (K,) int64, strictly increasing. knot_states: (N, K, 11) state arrays, or
    (N, K, 3) poses (other columns 0). sample_time_us: (S,) int64, clipped to [first, last] knot as
    ``get_trajectory_as_array`` does. Linear columns follow ``interp1d`` exactly; the heading is
    unwrapped over the knots, interpolated, then ``principal_value``-wrapped. Steering rate and
    angular rates come back 0.
    """
    knot_t, knots = _checked_knots(knot_time_us, knot_states)
    t = np.clip(np.asarray(sample_time_us, dtype=np.int64), knot_t[0], knot_t[-1])  # (S,)
    out = np.zeros((len(t), STATE_SIZE, knots.shape[0]), dtype=np.float64)  # (S, 11, N)
    out[:, [X, Y, HEADING]] = _sample_pose_rows(knot_t, knots, t).transpose(1, 0, 2)
    if knots.shape[2] == STATE_SIZE:
        out[:, DYNAMIC_COLUMNS] = _interpolate(knot_t, knots[:, :, DYNAMIC_COLUMNS].transpose(1, 2, 0), t)
    return out.transpose(2, 0, 1)  # (N, S, 11) view


def _candidate_knots(poses: np.ndarray, ego: EgoState, candidate_sampling: Sampling) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (candidate_sampling.num_poses, 3) or not np.isfinite(poses).all():
        raise ShapeError(f"candidate poses must be finite (N, {candidate_sampling.num_poses}, 3), got {poses.shape}")
    knots = np.empty((poses.shape[0], candidate_sampling.num_poses + 1, 3), dtype=np.float64)  # (N, P+1, 3)
    knots[:, 0] = ego.rear_axle
    knots[:, 1:] = relative_to_absolute(poses, ego.rear_axle)
    return knots


def candidate_poses(poses: np.ndarray, ego: EgoState, sampling: Sampling = PROPOSAL_SAMPLING,
                    candidate_sampling: Sampling = CANDIDATE_SAMPLING) -> np.ndarray:
    """The x, y, heading columns of ``candidate_states``, all the simulator reads.  (N, P, 3) → (N, S, 3)

    Returned as a view of a pose-major (3, S, N) buffer, which ``simulate`` reads without a copy.
    """
    knot_t = knot_times_us(ego.time_us, candidate_sampling)
    t = np.clip(sample_times_us(ego.time_us, sampling), knot_t[0], knot_t[-1])
    return _sample_pose_rows(knot_t, _candidate_knots(poses, ego, candidate_sampling), t).transpose(2, 1, 0)


def candidate_states(poses: np.ndarray, ego: EgoState, sampling: Sampling = PROPOSAL_SAMPLING,
                     candidate_sampling: Sampling = CANDIDATE_SAMPLING) -> np.ndarray:
    """Reference states of candidates given as ego-frame rear-axle poses.  (N, P, 3) → (N, S, 11)

    NAVSIM ``transform_trajectory`` + ``get_trajectory_as_array``: poses to global with homogeneous
    matrices; knots = [initial ego state] + poses with zero velocity, acceleration and steering.
    Only the poses matter downstream, but the ramps of the other columns are reproduced too.
    """
    knot_t = knot_times_us(ego.time_us, candidate_sampling)
    sample_t = sample_times_us(ego.time_us, sampling)
    states = sample_poses(knot_t, _candidate_knots(poses, ego, candidate_sampling), sample_t)  # (N, S, 11)
    # velocity, acceleration and steering ramp from the logged values to the knots' zeros, the
    # same for every candidate
    dynamic = np.zeros((1, len(knot_t), STATE_SIZE), dtype=np.float64)
    dynamic[0, 0] = ego_state_array(ego)
    states[..., DYNAMIC_COLUMNS] = sample_poses(knot_t, dynamic, sample_t)[..., DYNAMIC_COLUMNS]
    return states
