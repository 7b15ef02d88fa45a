"""Candidate interpolation + LQR/bicycle simulator against the official v1.1 outputs of set_a.

Besides the conformance data, the simulator is checked against a small dense reimplementation
written straight from spec §8 (per-proposal pseudo-inverses, 3×3 lateral matrices), so that the
closed forms of the fast path are tested on arbitrary trajectories too.
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from clear_data.errors import ShapeError
from clear_data.geometry import EGO_WHEEL_BASE, principal_value, wrap
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.config import HEADING, STATE_SIZE, STEERING, VX, X, Y
from clear_data.pdm.records import EgoState
from clear_data.pdm.simulation.simulator import _wrap, fit_profiles, simulate
from clear_data.pdm.simulation.trajectory import candidate_poses, candidate_states, sample_poses, sample_times_us

COLUMNS = ("x", "y", "heading", "vx", "vy", "ax", "ay", "steering", "steering_rate", "angular_vel", "angular_accel")
TOLERANCE = 1e-9  # official reruns differ by 6e-16; our trig differs from the reference SVML by ulps


def _list3(column) -> np.ndarray:
    return np.asarray(column.to_pylist(), dtype=np.float64)


@pytest.fixture(scope="module")
def scenes(set_a, set_a_dataset):
    """scene token → (EgoState from the ingested logs, pdm_closed.parquet row)."""
    rows = pq.read_table(set_a / "pdm_closed.parquet").to_pylist()
    out = {}
    for row in rows:
        (inputs,) = log_scene_inputs(set_a_dataset, "synthetic", row["log_name"], {row["scene_token"]})
        out[row["scene_token"]] = (inputs.ego_state(), row)
    return out


@pytest.fixture(scope="module")
def pools(set_a, scenes):
    """scene token → (candidate poses (N, 8, 3), official simulated states (N, 41, 11), kinds)."""
    cand = pq.read_table(set_a / "candidates.parquet")
    sim = pq.read_table(set_a / "simulated.parquet")
    sim_index = {(t, c): i for i, (t, c) in enumerate(zip(sim["scene_token"].to_pylist(), sim["candidate_id"].to_pylist()))}
    tokens = np.asarray(cand["scene_token"].to_pylist())
    poses = _list3(cand["poses"])
    simulated = _list3(sim["simulated_states"])
    order = np.array([sim_index[(t, c)] for t, c in zip(tokens, cand["candidate_id"].to_pylist())])
    kinds = np.asarray(cand["kind"].to_pylist())
    return {t: (poses[tokens == t], simulated[order[tokens == t]], kinds[tokens == t]) for t in scenes}


def test_initial_state_from_logs_equals_metric_cache(scenes):
    for token, (ego, row) in scenes.items():
        assert ego.time_us == row["initial_time_us"], token
        np.testing.assert_array_equal(ego.rear_axle, row["initial_ego_rear_axle"], err_msg=token)
        np.testing.assert_array_equal(ego.velocity, np.float32(row["initial_ego_velocity"]), err_msg=token)
        np.testing.assert_array_equal(ego.acceleration, np.float32(row["initial_ego_acceleration"]), err_msg=token)


def test_pdm_closed_trajectory_sampling_is_bit_exact(scenes):
    for token, (ego, row) in scenes.items():
        knots = np.zeros((1, len(row["pdm_closed_time_us"]), STATE_SIZE))
        knots[0, :, :3] = row["pdm_closed_rear_axle"]
        knots[0, :, 3:5] = row["pdm_closed_velocity"]
        knots[0, :, 5:7] = row["pdm_closed_acceleration"]
        knots[0, :, 7] = row["pdm_closed_steering"]
        states = sample_poses(np.asarray(row["pdm_closed_time_us"]), knots, sample_times_us(ego.time_us))[0]
        expected = np.asarray(row["pdm_states_41"])
        assert np.array_equal(states, expected), f"{token}: max diff {np.abs(states - expected).max()}"


def test_simulated_states_match_official(pools, scenes):
    worst = np.zeros(STATE_SIZE)  # max |ours − official| per state column over all candidates
    count = 0
    for token, (poses, expected, kinds) in pools.items():
        ego = scenes[token][0]
        states = candidate_states(poses, ego)
        assert np.array_equal(states[..., :3], candidate_poses(poses, ego)), token
        ours = simulate(states, ego)
        assert np.array_equal(ours, simulate(candidate_poses(poses, ego), ego)), token
        diff = np.abs(ours - expected)  # (N, 41, 11)
        worst = np.maximum(worst, diff.max(axis=(0, 1)))
        bad = np.flatnonzero(diff.max(axis=(1, 2)) > TOLERANCE)
        assert bad.size == 0, f"{token}: {list(kinds[bad][:5])} off by {diff[bad].max():.3g}"
        count += len(poses)
    assert count == 2078
    report = ", ".join(f"{name} {value:.1e}" for name, value in zip(COLUMNS, worst))
    print(f"\nset_a simulated states, max |diff| per column over {count} candidates: {report}")
    assert worst.max() <= TOLERANCE


# ---------------------------------------------------------------------------------------------
# dense reference: spec §8 written out with per-proposal matrices


def _reference_simulate(poses: np.ndarray, ego: EgoState) -> np.ndarray:
    """(N, 41, 3) reference poses → (N, 41, 11), the slow way (official formulation)."""
    dt, tau, length, h = 0.1, 100000 * 1e-6, EGO_WHEEL_BASE, 10
    n, m = poses.shape[0], poses.shape[1] - 1
    delta = np.diff(poses, axis=1)
    rows = np.zeros((n, 2 * m, m))  # velocity design matrix
    for k in range(m):
        for c, trig in ((0, np.cos), (1, np.sin)):
            rows[:, 2 * k + c, 0] = dt * trig(poses[:, k, 2])
            rows[:, 2 * k + c, 1 : k + 1] = dt**2 * trig(poses[:, k, 2])[:, None]
    reg = np.zeros((m - 2, m))
    reg[np.arange(m - 2), np.arange(1, m - 1)] = -1.0
    reg[m - 3, m - 1] = 1.0  # the official band keeps a single +1
    normal = np.einsum("bri,brj->bij", rows, rows) + 1e-4 * reg.T @ reg
    z = np.einsum("bij,brj,br->bi", np.linalg.pinv(normal), rows, delta[..., :2].reshape(n, -1))
    vel = z[:, :1] + np.concatenate([np.zeros((n, 1)), np.cumsum(z[:, 1:] * dt, axis=1)], axis=1)
    rows_k = np.tril(np.ones((m, m)))[None] * (vel * dt**2)[:, :, None]
    rows_k[:, :, 0] = vel * dt
    q = 1e-2 * np.eye(m)
    q[0, 0] = 1e-10
    normal_k = np.einsum("bri,brj->bij", rows_k, rows_k) + q
    w = np.einsum("bij,brj,br->bi", np.linalg.pinv(normal_k), rows_k, wrap(delta[..., 2]))
    kappa = w[:, :1] + np.concatenate([np.zeros((n, 1)), np.cumsum(w[:, 1:] * dt, axis=1)], axis=1)

    out = np.zeros((n, m + 1, STATE_SIZE))
    out[:, 0, :2], out[:, 0, 2] = ego.rear_axle[:2], ego.rear_axle[2]
    out[:, 0, 3:5], out[:, 0, 5:7] = ego.velocity, ego.acceleration
    for i in range(m):
        s, r = out[:, i], poses[:, i]
        lateral = -(s[:, 0] - r[:, 0]) * np.sin(r[:, 2]) + (s[:, 1] - r[:, 1]) * np.cos(r[:, 2])
        e = np.stack([lateral, wrap(s[:, 2] - r[:, 2]), s[:, 7]], 1)
        j = min(i + h, m - 1)
        v_ref, v = vel[:, j], s[:, 3]
        window = kappa[:, np.minimum(np.arange(i, i + h), j)]
        stop = (v_ref <= 0.2) & (v <= 0.2)
        accel = np.where(stop, -0.5 * (v - v_ref), -(10.0 / 11.0) * (v - v_ref))
        a_mat, b_vec, g_vec = np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), np.zeros((n, 3))
        for k in range(h):
            v_k = v + k * accel * dt
            step = np.tile(np.eye(3), (n, 1, 1))
            step[:, 0, 1], step[:, 1, 2] = v_k * dt, v_k * dt / length
            a_mat = step @ a_mat
            b_vec = np.einsum("bij,bj->bi", step, b_vec) + [0.0, 0.0, dt]
            g_vec = np.einsum("bij,bj->bi", step, g_vec) + np.stack([0 * v_k, -v_k * window[:, k] * dt, 0 * v_k], 1)
        err = np.einsum("bij,bj->bi", a_mat, e) + g_vec
        err[:, 1:] = wrap(err[:, 1:])
        qd = np.array([1.0, 10.0, 0.0])
        rate = np.where(stop, 0.0, -(b_vec * qd * err).sum(1) / ((b_vec * qd * b_vec).sum(1) + 1.0))
        a_f = tau / (tau + 0.2) * (accel - s[:, 5]) + s[:, 5]
        d_f = tau / (tau + 0.05) * (tau * rate) + s[:, 7]
        nxt = out[:, i + 1]
        nxt[:, 0] = s[:, 0] + v * np.cos(s[:, 2]) * tau
        nxt[:, 1] = s[:, 1] + v * np.sin(s[:, 2]) * tau
        nxt[:, 2] = principal_value(s[:, 2] + v * np.tan(s[:, 7]) / length * tau)
        nxt[:, 3], nxt[:, 5] = v + a_f * tau, a_f
        nxt[:, 7] = np.clip(d_f, -np.pi / 3, np.pi / 3)
        nxt[:, 8] = (d_f - s[:, 7]) / tau
        nxt[:, 9] = nxt[:, 3] * np.tan(nxt[:, 7]) / length
        nxt[:, 10] = (nxt[:, 9] - s[:, 9]) / tau
    return out


def _random_pool(seed: int, n: int = 48) -> tuple[np.ndarray, EgoState]:
    """Smooth unicycle candidates (some stopped, some reversing) around a generic ego state."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    speed, curv = rng.uniform(0.0, 20.0, n), rng.uniform(-0.15, 0.15, n)
    heading = curv[:, None] * speed[:, None] * t + rng.normal(0.0, 0.03, (n, 8))
    step = speed[:, None] * 0.5
    poses = np.stack([np.cumsum(step * np.cos(heading), 1), np.cumsum(step * np.sin(heading), 1), heading], -1)
    poses[:4] = 0.0
    poses[4:8, :, 0] *= -1.0
    ego = EgoState(
        np.array([664012.3456789, 3997000.987654, rng.uniform(-np.pi, np.pi)]),
        np.float32([rng.uniform(0.0, 15.0), rng.normal(0.0, 0.3)]),
        np.float32(rng.normal(0.0, 1.0, 2)),
        1631000001623457 + int(rng.integers(0, 10**9)),
    )
    return poses, ego


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_path_matches_dense_reference(seed):
    poses, ego = _random_pool(seed)
    reference = candidate_poses(poses, ego)
    ours = simulate(reference, ego)
    dense = _reference_simulate(np.ascontiguousarray(reference), ego)
    diff = np.abs(ours - dense).max(axis=(0, 1))
    assert diff.max() < 1e-10, dict(zip(COLUMNS, diff))
    assert diff[[X, Y, HEADING, VX]].max() < 1e-9


def test_profiles_follow_a_constant_speed_line():
    t = np.arange(41) * 0.1
    poses = np.stack([7.0 * t, np.zeros(41), np.zeros(41)], -1)[None]
    velocity, curvature = fit_profiles(poses)
    np.testing.assert_allclose(velocity, 7.0, atol=1e-10)
    np.testing.assert_allclose(curvature, 0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# hand-built worlds


def _ego(speed: float, t0_us: int = 0) -> EgoState:
    return EgoState(np.array([100.0, 50.0, 0.0]), np.array([speed, 0.0]), np.zeros(2), t0_us)


def test_straight_constant_speed_tracks_exactly():
    poses = np.zeros((1, 8, 3))
    poses[0, :, 0] = 5.0 * np.arange(1, 9)  # 10 m/s
    out = simulate(candidate_states(poses, _ego(10.0)), _ego(10.0))[0]
    assert np.all(out[:, Y] == 50.0) and np.all(out[:, HEADING] == 0.0) and np.all(out[:, STEERING] == 0.0)
    np.testing.assert_allclose(out[:, VX], 10.0, atol=1e-12)
    np.testing.assert_allclose(out[:, X], 100.0 + 10.0 * np.arange(41) * 0.1, atol=1e-9)


def test_standing_still_stays_put():
    out = simulate(candidate_states(np.zeros((1, 8, 3)), _ego(0.0)), _ego(0.0))[0]
    assert np.array_equal(out, np.broadcast_to(out[0], out.shape))


def test_braking_to_a_standstill_reference():
    out = simulate(candidate_states(np.zeros((1, 8, 3)), _ego(10.0)), _ego(10.0))[0]
    assert np.all(np.diff(out[:, VX]) < 0.0) and 0.0 < out[-1, VX] < 0.2  # stopping controller at the end
    assert np.all(np.diff(out[:, X]) > 0.0) and out[-1, X] - 100.0 < 12.0


def test_tight_arc_saturates_the_steering():
    t = 0.5 * np.arange(1, 9)
    k, v = 1.0, 5.0
    arc = np.stack([np.sin(k * v * t) / k, (1 - np.cos(k * v * t)) / k, k * v * t], -1)[None]
    out = simulate(candidate_states(arc, _ego(v)), _ego(v))[0]
    assert out[:, STEERING].max() == np.pi / 3 and np.abs(out[:, STEERING]).max() == np.pi / 3  # clipped
    assert out[10, HEADING] > 0.5  # turning left


def test_same_inputs_same_bits():
    poses, ego = _random_pool(3)
    assert np.array_equal(simulate(candidate_states(poses, ego), ego), simulate(candidate_states(poses, ego), ego))


def test_wraps():
    rng = np.random.default_rng(4)
    angles = np.concatenate([rng.uniform(-np.pi, np.pi, 10000), rng.uniform(-20, 20, 1000), [np.pi, -np.pi, 0.0]])
    np.testing.assert_allclose(_wrap(angles), wrap(angles), rtol=0, atol=4 * np.spacing(np.pi))
    inside = np.abs(angles) <= np.pi
    assert np.all(np.abs(_wrap(angles[inside]) - wrap(angles[inside])) <= np.spacing(np.abs(angles[inside])) + 1e-300)
    shifted = np.concatenate([angles, [np.nextafter(np.pi, 0), np.nextafter(-np.pi, -4.0), 2 * np.pi, -0.0]])
    plain = (shifted + np.pi) % (2.0 * np.pi) - np.pi
    assert np.array_equal(principal_value(shifted), plain)


def test_bad_shapes_raise():
    ego = _ego(5.0)
    with pytest.raises(ShapeError):
        candidate_states(np.zeros((2, 7, 3)), ego)
    with pytest.raises(ShapeError):
        candidate_states(np.full((1, 8, 3), np.nan), ego)
    with pytest.raises(ShapeError):
        simulate(np.zeros((2, 40, 3)), ego)
    with pytest.raises(ShapeError):
        sample_poses(np.array([0, 0]), np.zeros((1, 2, 3)), np.array([0]))
