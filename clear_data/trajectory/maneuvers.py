"""Maneuver classes of a trajectory, from its geometry alone (no map, no driving command).

The labels feed CLEAR's auxiliary maneuver head and describe vocabulary entries, so they must be
cheap, deterministic and explainable. Every trajectory is ``T`` poses ``[x, y, heading]`` in the
ego rear-axle frame at ``t = dt, 2 dt, …`` (NAVSIM: 8 poses at 0.5 s); the ego starts at the
origin with heading 0, x forward and y to the left (positive heading = turning left).

Quantities (per trajectory, the origin prepended as pose 0):

* ``heading_change`` — the sum of wrapped heading increments between consecutive poses, so a
  U-turn crossing ±π counts as ≈ ±π, never as a small angle of the opposite sign;
* ``signed_progress`` — segment lengths projected on the mean heading of their end poses; negative
  when the ego drives backwards;
* ``path_length``, ``end_speed`` (last segment / dt), ``max_speed`` (max of ``speed0`` and every
  segment's speed);
* ``lateral_offset`` — distance of the end point to the left of the chord a constant-curvature arc
  with the same heading change would follow (angle ``heading_change / 2``): ≈ 0 on any curve, the
  lane offset for a lane change.

Rules, first match wins (thresholds in :class:`ManeuverConfig`):

1. ``reverse``   — ``signed_progress < -reverse_min_progress_m``;
2. ``u_turn``    — ``|heading_change| >= u_turn_min_heading_rad``;
3. ``stop``      — ends at rest (``end_speed < stop_max_end_speed_mps``), or is braking to rest:
   ``end_speed < stop_braking_end_speed_mps`` and ``end_speed <= stop_braking_speed_ratio * max_speed``;
4. ``creep``     — ``max_speed <= creep_max_speed_mps`` (slow throughout, still moving);
5. ``left_turn`` / ``right_turn`` — ``|heading_change| >= turn_min_heading_rad`` and the mean
   radius ``path_length / |heading_change| <= turn_max_mean_radius_m`` (road curves of larger
   radius stay ``straight``: the class means "follow the road");
6. ``lane_change_left`` / ``lane_change_right`` — ``|lateral_offset| >= lane_change_min_offset_m``
   and ``|heading_change| <= lane_change_max_heading_rad`` (the ego ends parallel to its start);
   a lane change still in progress at the horizon stays ``straight``;
7. ``straight``  — everything else.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from clear_data.errors import ShapeError


class Maneuver(IntEnum):
    """On-disk codes: append new classes, never renumber."""

    STRAIGHT = 0
    LEFT_TURN = 1
    RIGHT_TURN = 2
    LANE_CHANGE_LEFT = 3
    LANE_CHANGE_RIGHT = 4
    STOP = 5
    CREEP = 6
    U_TURN = 7
    REVERSE = 8


MANEUVER_NAMES: tuple[str, ...] = tuple(m.name.lower() for m in Maneuver)


@dataclass(frozen=True)
class ManeuverConfig:
    dt_s: float = 0.5  # pose spacing
    reverse_min_progress_m: float = 1.0
    u_turn_min_heading_rad: float = 2.356  # 135°
    stop_max_end_speed_mps: float = 0.5
    stop_braking_end_speed_mps: float = 3.0
    stop_braking_speed_ratio: float = 0.3
    creep_max_speed_mps: float = 2.5
    turn_min_heading_rad: float = 0.5  # ≈ 29°
    turn_max_mean_radius_m: float = 40.0
    lane_change_min_offset_m: float = 2.0
    lane_change_max_heading_rad: float = 0.25  # ≈ 14°


@dataclass(frozen=True)
class ManeuverFeatures:
    """The geometric quantities the rules read, each (N,); kept for inspection and tests."""

    heading_change: np.ndarray  # rad, unwrapped
    signed_progress: np.ndarray  # m
    path_length: np.ndarray  # m
    end_speed: np.ndarray  # m/s
    max_speed: np.ndarray  # m/s
    lateral_offset: np.ndarray  # m, + = left


def _check(poses, speed0) -> tuple[np.ndarray, np.ndarray]:
    poses = np.asarray(poses, dtype=np.float64)
    speed0 = np.asarray(speed0, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or poses.shape[1] < 1:
        raise ShapeError(f"maneuvers: poses must be (N, T>=1, 3), got {poses.shape}")
    if speed0.shape != poses.shape[:1]:
        raise ShapeError(f"maneuvers: speed0 must be ({poses.shape[0]},), got {speed0.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(speed0).all()):
        bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)) | ~np.isfinite(speed0))
        raise ShapeError(f"maneuvers: non-finite poses or speed0 in rows {bad[:20].tolist()}")
    return poses, speed0


def maneuver_features(poses, speed0, config: ManeuverConfig = ManeuverConfig()) -> ManeuverFeatures:
    """poses (N, T, 3) ego frame, speed0 (N,) m/s → per-trajectory quantities of the rules."""
    poses, speed0 = _check(poses, speed0)
    n = poses.shape[0]
    path = np.concatenate([np.zeros((n, 1, 3)), poses], axis=1)  # (N, T+1, 3)
    seg = np.diff(path[..., :2], axis=1)  # (N, T, 2)
    seg_len = np.hypot(seg[..., 0], seg[..., 1])  # (N, T)
    dh = np.diff(path[..., 2], axis=1)
    dh = np.arctan2(np.sin(dh), np.cos(dh))  # (N, T) wrapped increments
    heading = np.concatenate([np.zeros((n, 1)), np.cumsum(dh, axis=1)], axis=1)  # (N, T+1) unwrapped
    mid = heading[:, :-1] + 0.5 * dh  # (N, T)
    along = seg[..., 0] * np.cos(mid) + seg[..., 1] * np.sin(mid)  # (N, T)
    heading_change = heading[:, -1]  # (N,)
    half = 0.5 * heading_change
    end = poses[:, -1, :2]  # (N, 2)
    lateral = -np.sin(half) * end[:, 0] + np.cos(half) * end[:, 1]  # (N,)
    speeds = seg_len / config.dt_s  # (N, T)
    return ManeuverFeatures(
        heading_change=heading_change,
        signed_progress=along.sum(axis=1),
        path_length=seg_len.sum(axis=1),
        end_speed=speeds[:, -1],
        max_speed=np.maximum(np.abs(speed0), speeds.max(axis=1)),
        lateral_offset=lateral,
    )


def classify_features(f: ManeuverFeatures, config: ManeuverConfig = ManeuverConfig()) -> np.ndarray:
    """Apply the rules of the module docstring to precomputed features → (N,) int8 codes."""
    c = config
    turn_abs = np.abs(f.heading_change)
    reverse = f.signed_progress < -c.reverse_min_progress_m
    u_turn = turn_abs >= c.u_turn_min_heading_rad
    stop = (f.end_speed < c.stop_max_end_speed_mps) | (
        (f.end_speed < c.stop_braking_end_speed_mps) & (f.end_speed <= c.stop_braking_speed_ratio * f.max_speed)
    )
    creep = f.max_speed <= c.creep_max_speed_mps
    turn = (turn_abs >= c.turn_min_heading_rad) & (f.path_length <= c.turn_max_mean_radius_m * turn_abs)
    lane_change = (np.abs(f.lateral_offset) >= c.lane_change_min_offset_m) & (turn_abs <= c.lane_change_max_heading_rad)
    left = f.heading_change > 0
    conditions = [
        reverse,
        u_turn,
        stop,
        creep,
        turn & left,
        turn & ~left,
        lane_change & (f.lateral_offset > 0),
        lane_change & (f.lateral_offset < 0),
    ]
    choices = [Maneuver.REVERSE, Maneuver.U_TURN, Maneuver.STOP, Maneuver.CREEP, Maneuver.LEFT_TURN,
               Maneuver.RIGHT_TURN, Maneuver.LANE_CHANGE_LEFT, Maneuver.LANE_CHANGE_RIGHT]
    return np.select(conditions, [int(m) for m in choices], default=int(Maneuver.STRAIGHT)).astype(np.int8)


def classify_maneuvers(poses, speed0, config: ManeuverConfig = ManeuverConfig()) -> np.ndarray:
    """poses (N, T, 3) ego rear-axle frame, speed0 (N,) initial speed in m/s → (N,) int8 :class:`Maneuver` codes."""
    return classify_features(maneuver_features(poses, speed0, config), config)


def maneuver_names(codes) -> np.ndarray:
    """(N,) codes → (N,) names (``MANEUVER_NAMES``); unknown codes raise."""
    codes = np.asarray(codes)
    if codes.size and (codes.min() < 0 or codes.max() >= len(MANEUVER_NAMES)):
        bad = codes[(codes < 0) | (codes >= len(MANEUVER_NAMES))]
        raise ShapeError(f"maneuvers: unknown codes {np.unique(bad).tolist()} (known 0..{len(MANEUVER_NAMES) - 1})")
    return np.asarray(MANEUVER_NAMES, dtype=object)[codes.astype(np.int64)]
