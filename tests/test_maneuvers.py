"""Maneuver rules on hand-built trajectories (8 poses at 0.5 s, ego frame)."""

from __future__ import annotations

import numpy as np
import pytest

from clear_data.errors import ShapeError
from clear_data.trajectory.maneuvers import (
    MANEUVER_NAMES,
    Maneuver,
    ManeuverConfig,
    classify_maneuvers,
    maneuver_features,
    maneuver_names,
)

T = np.arange(1, 9) * 0.5  # (8,) s


def unicycle(speed0: float, accel: float = 0.0, curvature: float = 0.0, substeps: int = 50) -> np.ndarray:
    """(8, 3) poses of a constant-acceleration, constant-curvature drive from the origin."""
    h = 0.5 / substeps
    x = y = heading = 0.0
    v = speed0
    out = []
    for step in range(8 * substeps):
        v_next = max(v + accel * h, 0.0)
        ds = 0.5 * (v + v_next) * h
        x += ds * np.cos(heading + 0.5 * ds * curvature)
        y += ds * np.sin(heading + 0.5 * ds * curvature)
        heading += ds * curvature
        v = v_next
        if (step + 1) % substeps == 0:
            out.append([x, y, (heading + np.pi) % (2 * np.pi) - np.pi])
    return np.array(out)


def lane_change(speed: float, offset: float) -> np.ndarray:
    """Constant speed along x, smoothstep lateral offset finishing at 4 s; heading = path tangent."""
    s = T / 4.0
    x = speed * T
    y = offset * (3 * s**2 - 2 * s**3)
    dy_dx = offset * (6 * s - 6 * s**2) / 4.0 / speed
    return np.stack([x, y, np.arctan(dy_dx)], axis=-1)


CASES = {
    "straight": (unicycle(10.0), 10.0, Maneuver.STRAIGHT),
    "gentle_curve": (unicycle(15.0, curvature=1 / 200), 15.0, Maneuver.STRAIGHT),  # Δh 0.3 rad, y ≈ 9 m
    "left_turn": (unicycle(6.0, curvature=1 / 15), 6.0, Maneuver.LEFT_TURN),
    "right_turn": (unicycle(6.0, curvature=-1 / 15), 6.0, Maneuver.RIGHT_TURN),
    "lane_change_left": (lane_change(10.0, 3.5), 10.0, Maneuver.LANE_CHANGE_LEFT),
    "lane_change_right": (lane_change(10.0, -3.5), 10.0, Maneuver.LANE_CHANGE_RIGHT),
    "stop_at_rest": (unicycle(8.0, accel=-3.0), 8.0, Maneuver.STOP),
    "stop_braking": (unicycle(10.0, accel=-2.2), 10.0, Maneuver.STOP),  # 1.2 m/s left at 4 s
    "stationary": (np.zeros((8, 3)), 0.0, Maneuver.STOP),
    "creep": (unicycle(1.2), 1.2, Maneuver.CREEP),
    "u_turn_left": (unicycle(5.0, curvature=1 / 6), 5.0, Maneuver.U_TURN),  # Δh 3.3 rad: headings cross ±π
    "u_turn_right": (unicycle(5.0, curvature=-1 / 6), 5.0, Maneuver.U_TURN),
    "reverse": (np.stack([-2.0 * T, np.zeros(8), np.zeros(8)], axis=-1), 0.0, Maneuver.REVERSE),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_each_class_on_a_hand_built_trajectory(name):
    poses, speed0, expected = CASES[name]
    got = classify_maneuvers(poses[None], np.array([speed0]))
    assert got.dtype == np.int8
    assert Maneuver(int(got[0])) == expected, (name, maneuver_features(poses[None], np.array([speed0])))


def test_batched_call_equals_one_by_one_and_covers_every_class():
    names = sorted(CASES)
    poses = np.stack([CASES[n][0] for n in names])  # (N, 8, 3)
    speed0 = np.array([CASES[n][1] for n in names])
    batched = classify_maneuvers(poses, speed0)
    single = np.array([classify_maneuvers(poses[i:i + 1], speed0[i:i + 1])[0] for i in range(len(names))])
    np.testing.assert_array_equal(batched, single)
    assert set(maneuver_names(batched)) == set(MANEUVER_NAMES)


def test_u_turn_heading_change_is_unwrapped():
    poses = CASES["u_turn_left"][0]
    assert poses[:, 2].min() < -2.0 and poses[:, 2].max() > 2.0  # the raw headings do cross ±π
    f = maneuver_features(poses[None], np.array([5.0]))
    assert f.heading_change[0] == pytest.approx(20.0 / 6.0, abs=1e-3)


def test_labels_ignore_heading_representation():
    names = sorted(CASES)
    poses = np.stack([CASES[n][0] for n in names])
    speed0 = np.array([CASES[n][1] for n in names])
    shifted = poses.copy()
    shifted[..., 2] += 2 * np.pi * np.array([1, -1, 2, 0, 1, -2, 1, 0])  # same headings, other branches
    np.testing.assert_array_equal(classify_maneuvers(poses, speed0), classify_maneuvers(shifted, speed0))


def test_thresholds_come_from_the_config():
    poses, speed0, _ = CASES["left_turn"]
    strict = ManeuverConfig(turn_min_heading_rad=2.0)
    assert classify_maneuvers(poses[None], np.array([speed0]), strict)[0] == Maneuver.STRAIGHT
    poses, speed0, _ = CASES["creep"]
    assert classify_maneuvers(poses[None], np.array([speed0]), ManeuverConfig(creep_max_speed_mps=1.0))[0] == Maneuver.STRAIGHT


def test_bad_inputs_raise_named_errors():
    with pytest.raises(ShapeError):
        classify_maneuvers(np.zeros((2, 8)), np.zeros(2))
    with pytest.raises(ShapeError):
        classify_maneuvers(np.zeros((2, 8, 3)), np.zeros(3))
    bad = np.zeros((2, 8, 3))
    bad[1, 4, 0] = np.nan
    with pytest.raises(ShapeError, match=r"\[1\]"):
        classify_maneuvers(bad, np.zeros(2))
    with pytest.raises(ShapeError):
        maneuver_names(np.array([0, 42]))
    assert classify_maneuvers(np.zeros((0, 8, 3)), np.zeros(0)).shape == (0,)


def test_conformance_experts(set_a_dataset):
    from clear_data.trajectory.experts import read_expert_futures

    experts = read_expert_futures(set_a_dataset)
    labels = dict(zip(experts.scene_token, maneuver_names(classify_maneuvers(experts.poses, experts.speed0))))
    assert labels["af95c2991b9d74d1"] == "left_turn"  # left turn from the south approach
    assert labels["cf434bdecf3f401d"] == "left_turn"  # inside the intersection, turning left
    assert labels["6db587d7db460a09"] == "right_turn"
    assert labels["f7b49fc99acbe8f8"] == "lane_change_left"  # passes a stopped car
    assert labels["da89aa60a24c01b7"] == "stop"  # queued, stationary
    assert labels["aaed70c749c4d212"] == "straight"  # R = 60 m road curve: follows the road
    assert labels["4497cbcc88d4fb93"] == "straight"
