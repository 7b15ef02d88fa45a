"""Objects relative to the ego path: the lead vehicle and the vulnerable road users near the path.

The ego path is the expert future (where the ego is about to drive), prefixed by the rear axle at
the origin and extended straight along its last heading. An object is placed on it by projecting
its box centre: ``s`` is the arc length of the projection from the rear axle, ``d`` the distance
to the path. Distances reported are from the ego's front bumper (``s - EGO_FRONT_LENGTH``), the
lead gap bumper to bumper (also minus half the vehicle's length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.geometry import EGO_FRONT_LENGTH
from clear_data.qa.config import QaConfig

VEHICLE = "vehicle"
VRU_CATEGORIES = ("pedestrian", "bicycle")


def ego_path(future: np.ndarray, length_m: float) -> np.ndarray:
    """Polyline of the ego path: origin, the future's positions, then straight on.  (8, 3) → (P, 2)"""
    points = np.concatenate([np.zeros((1, 2)), np.asarray(future, dtype=np.float64)[:, :2]])  # (9, 2)
    run = float(np.hypot(*np.diff(points, axis=0).T).sum())
    heading = float(future[-1, 2])
    extra = max(length_m - run, 1.0)
    tail = points[-1] + extra * np.array([np.cos(heading), np.sin(heading)])
    return np.concatenate([points, tail[None]])


def project(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` and distance ``d`` of each point's nearest projection on the path.  (N, 2) → (N,), (N,)"""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    a, b = path[:-1], path[1:]  # (S, 2)
    ab = b - a
    seg = np.hypot(ab[:, 0], ab[:, 1])  # (S,)
    cum = np.concatenate([[0.0], np.cumsum(seg)[:-1]])  # (S,) arc length at each segment start
    l2 = np.where(seg > 0, seg * seg, 1.0)
    rel = points[:, None, :] - a[None]  # (N, S, 2)
    t = np.clip(np.einsum("nsk,sk->ns", rel, ab) / l2, 0.0, 1.0) * (seg > 0)  # (N, S)
    foot = a[None] + t[..., None] * ab[None]
    dist = np.hypot(*(points[:, None, :] - foot).transpose(2, 0, 1))  # (N, S)
    best = np.argmin(dist, axis=1) if len(points) else np.zeros(0, np.int64)  # first segment on ties
    rows = np.arange(len(points))
    return cum[best] + t[rows, best] * seg[best], dist[rows, best]


@dataclass(frozen=True)
class LeadVehicle:
    track: str
    gap_m: float  # bumper to bumper along the path
    speed_mps: float


@dataclass(frozen=True)
class PathUsers:
    """Vulnerable road users near the path, nearest first."""

    tracks: tuple[str, ...]
    categories: tuple[str, ...]
    distances_m: tuple[float, ...]  # from the front bumper along the path
    lateral_m: tuple[float, ...]  # from the path

    @property
    def count(self) -> int:
        return len(self.tracks)


def _speed(velocity: np.ndarray) -> np.ndarray:
    return np.hypot(velocity[:, 0], velocity[:, 1])


def lead_vehicle(category, track, box, velocity, path: np.ndarray, config: QaConfig) -> LeadVehicle | None:
    """The nearest vehicle whose centre is within ``lead_half_width_m`` of the path, ahead of the front bumper."""
    s, d = project(box[:, :2], path)
    gap = s - box[:, 3] / 2.0 - EGO_FRONT_LENGTH  # (A,)
    ok = (np.asarray(category) == VEHICLE) & (d <= config.lead_half_width_m) & (s > EGO_FRONT_LENGTH)
    ok &= gap <= config.lead_horizon_m
    if not ok.any():
        return None
    rows = np.flatnonzero(ok)
    i = rows[np.lexsort((np.asarray(track).astype(str)[rows], gap[rows]))[0]]  # nearest; track token breaks ties
    return LeadVehicle(str(track[i]), float(max(gap[i], 0.0)), float(_speed(velocity[i:i + 1])[0]))


def path_users(category, track, box, path: np.ndarray, config: QaConfig) -> PathUsers:
    """Pedestrians and bicycles within ``vru_half_width_m`` of the path, 0 … ``vru_horizon_m`` ahead of the bumper."""
    s, d = project(box[:, :2], path)
    ahead = s - EGO_FRONT_LENGTH
    ok = np.isin(np.asarray(category, dtype=object), VRU_CATEGORIES) & (d <= config.vru_half_width_m)
    ok &= (ahead > 0) & (ahead <= config.vru_horizon_m)  # ahead of the front bumper
    rows = np.flatnonzero(ok)
    dist = ahead[rows]
    order = np.lexsort((np.asarray(track).astype(str)[rows], dist))
    rows, dist = rows[order], dist[order]
    return PathUsers(tuple(str(track[i]) for i in rows), tuple(str(category[i]) for i in rows),
                     tuple(float(v) for v in dist), tuple(float(d[i]) for i in rows))
