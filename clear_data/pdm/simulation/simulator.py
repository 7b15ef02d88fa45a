"""PDMSimulator: batch LQR tracker + kinematic bicycle (spec pdm-score-v1.md §8), batched over proposals.

Matches the official simulated states to ~1e-12 (set_a: max 4.7e-10 = 1 ulp of a UTM northing):

* The velocity fit's normal matrix does not depend on the proposal (the headings enter as
  cos² + sin²), so its pseudo-inverse is computed once and the fit is one (40, 40) @ (40, N).
* The curvature fit is the same least-squares problem written in the curvature values
  themselves, where it is tridiagonal: a vectorised Thomas sweep replaces N batched 40×40 pinvs.
* The lateral LQR's 10-step product of unipotent 3×3 matrices is summed in closed form: each
  entry that is not 0 or 1 is a quadratic in (speed, speed step) with integer coefficients, and
  the curvature terms are one (5, 10) @ (10, N) contraction.
* Angles within [-π, π] are taken as their own NAVSIM wrap: ``atan2(sin x, cos x)`` returns x up
  to an ulp, which is also how far our libm's trig is from the SVML trig of the reference runs.

Quirk kept from NAVSIM v1.1 (``_make_banded_difference_matrix`` overwrites its own +1 band): the
"jerk" penalty is 1e-4·(Σ_{i<37} a_i² + (a_38 − a_37)²), not a sum of acceleration differences.
The spec's §8.1 describes the intended band; the official code, and this module, do otherwise.

Arrays inside the time loop are state-major, (11, N), so every column is a contiguous row.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import EGO_WHEEL_BASE, principal_value
from clear_data.pdm.config import (
    ANGULAR_ACCEL,
    ANGULAR_VEL,
    AX,
    AY,
    HEADING,
    PROPOSAL_SAMPLING,
    STATE_SIZE,
    STEERING,
    STEERING_RATE,
    VX,
    VY,
    Sampling,
    X,
    Y,
)
from clear_data.pdm.records import EgoState
from clear_data.pdm.simulation.trajectory import ego_state_array


@dataclass(frozen=True)
class TrackerConfig:
    """BatchLQRTracker defaults; ``discretization_time_s`` is the proposal interval (PDMSimulator sets it)."""

    discretization_time_s: float = 0.1
    tracking_horizon: int = 10
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)  # lateral error, heading error, steering
    r_lateral: float = 1.0
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_proportional_gain: float = 0.5
    stopping_velocity_mps: float = 0.2


@dataclass(frozen=True)
class BicycleConfig:
    """BatchKinematicBicycleModel on the Pacifica."""

    wheel_base_m: float = EGO_WHEEL_BASE
    max_steering_angle_rad: float = np.pi / 3
    accel_time_constant_s: float = 0.2
    steering_angle_time_constant_s: float = 0.05

    @staticmethod
    def step_s(interval_s: float) -> float:
        """The step is a TimePoint difference: 0.1 s → 100000 µs → 0.09999999999999999 (≠ the LQR's 0.1)."""
        return int(interval_s * int(1e6)) * 1e-6


@dataclass(frozen=True)
class SimulatorConfig:
    """The tracker and vehicle model; the time grid is the metric's proposal ``Sampling``."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    bicycle: BicycleConfig = field(default_factory=BicycleConfig)


NAVSIM_SIMULATOR = SimulatorConfig()


def _wrap(angle: np.ndarray) -> np.ndarray:
    """NAVSIM's ``atan2(sin a, cos a)`` to within an ulp, without the trig for |a| ≤ π."""
    outside = np.abs(angle) > np.pi
    if outside.any():
        return np.where(outside, angle - 2.0 * np.pi * np.round(angle / (2.0 * np.pi)), angle)
    return angle


@lru_cache(maxsize=8)
def _velocity_fit_matrix(num_displacements: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """(M, M) map from along-heading displacements to (v0, a_0 … a_{M-2}), shared by every proposal.

    The official design matrix has rows ``(cos ψ_k, sin ψ_k)·w_j`` with w = (dt, dt², dt², …) for
    j ≤ k, so AᵀA = WᵀW with W[k, j] = w_j·[j ≤ k] whatever the headings, and
    Aᵀy = Wᵀ(cos ψ_k Δx_k + sin ψ_k Δy_k).
    """
    m = num_displacements
    w = np.tril(np.full((m, m), dt**2))  # (M, M)
    w[:, 0] = dt
    band = np.zeros((m - 2, m - 1))
    band[:, 1:] = np.eye(m - 2)
    band[:, :-1] = -np.eye(m - 2)  # overwrites the +1 band, as NAVSIM v1.1 does
    r = np.hstack([np.zeros((m - 2, 1)), band])  # (M-2, M)
    normal = w.T @ w + jerk_penalty * (r.T @ r)
    return np.linalg.pinv(normal, rcond=1e-15) @ w.T  # (M, M); rcond as numpy 1.23's default


def _profile(initial: np.ndarray, derivatives: np.ndarray, dt: float) -> np.ndarray:
    """``initial + [0, cumsum(derivatives·dt)]`` along axis 0.  (N,), (K, N) → (K+1, N)"""
    out = np.empty((derivatives.shape[0] + 1,) + derivatives.shape[1:])
    out[0] = 0.0
    np.cumsum(derivatives * dt, axis=0, out=out[1:])
    return out + initial


def _solve_symmetric_tridiagonal(diag: np.ndarray, off: float, rhs: np.ndarray) -> np.ndarray:
    """Thomas sweep for ``T x = rhs``; T has ``diag`` (M, N) and a constant off-diagonal.  → (M, N)

    T is a positive-definite M-matrix here, so the sweep needs no pivoting.
    """
    m = diag.shape[0]
    c = np.empty_like(diag)
    d = np.empty_like(diag)
    c[0] = off / diag[0]
    d[0] = rhs[0] / diag[0]
    for k in range(1, m):
        denom = diag[k] - off * c[k - 1]
        c[k] = off / denom
        d[k] = (rhs[k] - off * d[k - 1]) / denom
    for k in range(m - 2, -1, -1):  # back substitution in place
        d[k] -= c[k] * d[k + 1]
    return d


def _fit_profiles(x, y, heading, cos_h, sin_h, config: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles from time-major (T, N) poses.  → (T-1, N) each"""
    dt = config.discretization_time_s
    m = x.shape[0] - 1
    along = cos_h[:-1] * np.diff(x, axis=0) + sin_h[:-1] * np.diff(y, axis=0)  # (M, N), raw headings
    fit = _velocity_fit_matrix(m, dt, config.jerk_penalty)
    z = np.einsum("ij,jn->in", fit, along)  # (M, N): v0, a_0 … a_{M-2}; no BLAS threads
    velocity = _profile(z[0], z[1:], dt)  # (M, N)

    # min Σ (v_k dt κ_k − Δψ_k)² + ε κ_0² + (μ/dt²) Σ (κ_{k+1} − κ_k)²: the official fit in κ-space
    vdt = velocity * dt  # (M, N)
    smooth = config.curvature_rate_penalty / dt**2
    band = np.full((m, 1), 2.0 * smooth)
    band[0] = band[-1] = smooth
    band[0] += config.initial_curvature_penalty
    rhs = vdt * _wrap(np.diff(heading, axis=0))
    curvature = _solve_symmetric_tridiagonal(vdt * vdt + band, -smooth, rhs)  # (M, N)
    return velocity, curvature


def fit_profiles(poses: np.ndarray, config: TrackerConfig = TrackerConfig()) -> tuple[np.ndarray, np.ndarray]:
    """``get_velocity_curvature_profiles_with_derivatives_from_poses``: (N, T, 3) → velocity, curvature (N, T-1)."""
    x, y, heading = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).transpose(2, 1, 0))
    velocity, curvature = _fit_profiles(x, y, heading, np.cos(heading), np.sin(heading), config)
    return velocity.T, curvature.T


class _HorizonSums(NamedTuple):
    """Index sums over a tracking horizon, k = 0 … H-1 (pairs j < k), for the closed-form LQR."""

    s1: float  # Σ k
    s2: float  # Σ k²
    p0: float  # Σ_{j<k} 1
    p1: float  # Σ_{j<k} (j + k)
    p2: float  # Σ_{j<k} j k
    q0: float  # Σ_{j<k} j
    q1: float  # Σ_{j<k} j (j + k)
    q2: float  # Σ_{j<k} j² k
    kappa_weights: np.ndarray  # (5, H): 1, k, H-1-k, R_k + k(H-1-k), k R_k with R_k = Σ_{m>k} m


@lru_cache(maxsize=8)
def _horizon_sums(h: int) -> _HorizonSums:
    k = np.arange(h, dtype=np.float64)
    j, kk = (i.astype(np.float64) for i in np.triu_indices(h, 1))
    rest = np.array([k[i + 1 :].sum() for i in range(h)])
    weights = np.stack([np.ones(h), k, h - 1 - k, rest + k * (h - 1 - k), k * rest])
    pair_sums = (float(len(j)), (j + kk).sum(), (j * kk).sum(), j.sum(), (j * (j + kk)).sum(), (j * j * kk).sum())
    return _HorizonSums(k.sum(), (k * k).sum(), *pair_sums, weights)


def _track(s, ref, v_ref, kappa_sums, cfg: TrackerConfig, wheel_base: float):
    """One ``BatchLQRTracker.track_trajectory`` step → (acceleration, steering rate), each (N,).

    s: (11, N) current states. ref: (x, y, heading, cos, sin) of the reference at the same index,
    (N,) each. v_ref: (N,) profile velocity ``horizon`` steps ahead. kappa_sums: (5, N) the
    curvature window contracted with ``_horizon_sums(H).kappa_weights``.

    The lateral system ``e_H = A e_0 + B u + g`` is the product of H steps
    ``[[1, a_k, 0], [0, 1, b_k], [0, 0, 1]]`` (a = u dt, b = u dt/L), with B += (0, 0, dt) and
    g += (0, −u κ dt, 0) per step. Its non-trivial entries in closed form (sums over k < H):
    A01 = dt Σu_k, A12 = A01/L, A02 = (dt²/L) Σ_{j<k} u_j u_k, B2 = H dt, B1 = (dt²/L) Σ k u_k,
    B0 = (dt³/L) Σ_{j<k} j u_j u_k, g1 = −dt Σ u_k κ_k, g0 = −dt² Σ_{j<k} u_j u_k κ_j. The
    official loop sums the same terms in another order (differences ~1e-16 relative).
    """
    dt, h = cfg.discretization_time_s, cfg.tracking_horizon
    ref_x, ref_y, ref_h, ref_cos, ref_sin = ref
    lateral_error = -(s[X] - ref_x) * ref_sin + (s[Y] - ref_y) * ref_cos
    heading_error = _wrap(s[HEADING] - ref_h)
    steering, v = s[STEERING], s[VX]

    stop = (v_ref <= cfg.stopping_velocity_mps) & (v <= cfg.stopping_velocity_mps)
    b_lon = h * dt
    gain = -1 / (b_lon * cfg.q_longitudinal * b_lon + cfg.r_longitudinal) * b_lon * cfg.q_longitudinal
    accel = gain * (v - v_ref)
    any_stop = stop.any()
    if any_stop:
        accel = np.where(stop, -cfg.stopping_proportional_gain * (v - v_ref), accel)

    c = _horizon_sums(h)
    sv = accel * dt  # linearisation speed u_k = v + k·sv
    vv, vs, ss = v * v, v * sv, sv * sv
    k0, k1, k2, k3, k4 = kappa_sums
    a01 = dt * (h * v + c.s1 * sv)
    a12 = a01 / wheel_base
    a02 = dt * dt / wheel_base * (c.p0 * vv + c.p1 * vs + c.p2 * ss)
    b0 = dt**3 / wheel_base * (c.q0 * vv + c.q1 * vs + c.q2 * ss)
    b1 = dt * dt / wheel_base * (c.s1 * v + c.s2 * sv)
    b2 = h * dt
    g0 = -dt * dt * (vv * k2 + vs * k3 + ss * k4)
    g1 = -dt * (v * k0 + sv * k1)

    e0 = lateral_error + a01 * heading_error + a02 * steering + g0
    e1 = _wrap(heading_error + a12 * steering + g1)
    q0, q1, q2 = cfg.q_lateral
    tail = q0 * b0 * e0 + q1 * b1 * e1
    if q2 != 0.0:  # with q2 = 0 the steering term is an exact 0
        tail = tail + q2 * b2 * _wrap(steering)
    steering_rate = -tail / (q0 * b0 * b0 + q1 * b1 * b1 + q2 * b2 * b2 + cfg.r_lateral)
    if any_stop:
        steering_rate = np.where(stop, 0.0, steering_rate)
    return accel, steering_rate


def _propagate(s, accel, steering_rate, step_s: float, cfg: BicycleConfig, out: np.ndarray) -> None:
    """One ``BatchKinematicBicycleModel.propagate_state`` step, (11, N) → ``out`` (11, N).

    Commands pass a first-order lag; the pose integrates with the *current* speed and steering.
    The yaw rate v·tan(δ)/L of the current state is its stored angular velocity (the same float
    expression; 0 for the initial state, whose steering is 0).
    """
    v, heading, steering, a = s[VX], s[HEADING], s[STEERING], s[AX]
    accel_f = step_s / (step_s + cfg.accel_time_constant_s) * (accel - a) + a
    ideal_steering = step_s * steering_rate + steering
    steering_f = step_s / (step_s + cfg.steering_angle_time_constant_s) * (ideal_steering - steering) + steering
    steering_rate_f = (steering_f - steering) / step_s

    out[X] = s[X] + v * np.cos(heading) * step_s
    out[Y] = s[Y] + v * np.sin(heading) * step_s
    out[HEADING] = principal_value(heading + s[ANGULAR_VEL] * step_s)
    out[VX] = v + accel_f * step_s
    out[VY] = 0.0
    out[AX] = accel_f
    out[AY] = 0.0
    out[STEERING] = np.clip(steering + steering_rate_f * step_s, -cfg.max_steering_angle_rad, cfg.max_steering_angle_rad)
    out[STEERING_RATE] = steering_rate_f
    out[ANGULAR_VEL] = out[VX] * np.tan(out[STEERING]) / cfg.wheel_base_m
    out[ANGULAR_ACCEL] = (out[ANGULAR_VEL] - s[ANGULAR_VEL]) / step_s


def _reference_poses(reference, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    reference = np.asarray(reference, dtype=np.float64)
    if reference.ndim != 3 or reference.shape[1] < t or reference.shape[2] not in (3, STATE_SIZE):
        raise ShapeError(f"simulate: reference must be (N, ≥{t}, 3 or 11), got {reference.shape}")
    ref_x, ref_y, ref_h = np.ascontiguousarray(reference[:, :t, :3].transpose(2, 1, 0))  # (T, N) each
    if not (np.isfinite(ref_x).all() and np.isfinite(ref_y).all() and np.isfinite(ref_h).all()):
        raise ShapeError("simulate: reference poses hold non-finite values")
    return ref_x, ref_y, ref_h


def simulate(reference: np.ndarray, ego: EgoState, sampling: Sampling = PROPOSAL_SAMPLING,
             config: SimulatorConfig = NAVSIM_SIMULATOR) -> np.ndarray:
    """``PDMSimulator.simulate_proposals``: track reference poses from the initial ego state.

    reference: (N, T ≥ num_poses+1, 11) state arrays or (N, T, 3) poses; only x, y, heading of the
    first num_poses+1 are used. → (N, num_poses+1, 11); state 0 is the initial ego state.
    """
    return simulate_batches([reference], ego, sampling, config)[0]


def simulate_batches(references, ego: EgoState, sampling: Sampling = PROPOSAL_SAMPLING,
                     config: SimulatorConfig = NAVSIM_SIMULATOR) -> list[np.ndarray]:
    """``simulate`` of each batch (same ego), bit for bit, sharing one time loop.

    The per-step arithmetic is elementwise, so it runs over every batch's proposals at once (a
    single reference costs as much as the loop's overhead, ~7 ms); the velocity fit and the
    curvature contraction, whose float sums may depend on the batch shape, run per batch
    exactly as a lone ``simulate`` call runs them.
    """
    t = sampling.num_poses + 1
    poses = [_reference_poses(r, t) for r in references]  # (T, N_b) x, y, heading per batch
    tracker = replace(config.tracker, discretization_time_s=sampling.interval_s)  # as PDMSimulator does
    step_s = config.bicycle.step_s(sampling.interval_s)
    h = tracker.tracking_horizon
    weights = _horizon_sums(h).kappa_weights  # (5, H)

    trig = [(np.cos(ref_h), np.sin(ref_h)) for _, _, ref_h in poses]  # (T, N_b)
    fits = [_fit_profiles(*p, *c, tracker) for p, c in zip(poses, trig)]  # (M, N_b) velocity, curvature
    ref_x, ref_y, ref_h = (np.concatenate([p[k] for p in poses], axis=1) for k in range(3))  # (T, N)
    ref_cos, ref_sin = (np.concatenate([c[k] for c in trig], axis=1) for k in range(2))
    velocity = np.concatenate([v for v, _ in fits], axis=1)  # (M, N)
    m = velocity.shape[0]
    n = ref_x.shape[1]

    states = np.empty((t, STATE_SIZE, n))  # (T, 11, N)
    states[0] = ego_state_array(ego)[:, None]
    for i in range(sampling.num_poses):
        j = min(i + h, m - 1)
        window = np.minimum(np.arange(i, i + h), j)  # κ[i:j], then κ[j] repeated
        # (5, N): per batch, single-threaded BLAS on the batch's own (H, N_b) window
        kappa_sums = np.concatenate([weights @ curvature[window] for _, curvature in fits], axis=1)
        ref = (ref_x[i], ref_y[i], ref_h[i], ref_cos[i], ref_sin[i])
        accel, steering_rate = _track(states[i], ref, velocity[j], kappa_sums, tracker, config.bicycle.wheel_base_m)
        _propagate(states[i], accel, steering_rate, step_s, config.bicycle, states[i + 1])
    out = states.transpose(2, 0, 1)  # (N, T, 11) view of the state-major buffer
    ends = np.cumsum([p[0].shape[1] for p in poses])
    return [out[e - p[0].shape[1]:e] for e, p in zip(ends, poses)]
