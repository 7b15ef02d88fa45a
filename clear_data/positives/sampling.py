"""Farthest-point sampling of trajectories under the mean waypoint distance.

Distance: ``d(a, b) = mean_t ‖a_t − b_t‖`` over the 8 (x, y) waypoints, in metres. It is a metric
(a mean of Euclidean distances), so FPS keeps its 2-approximation guarantee for the k-centre
problem: with picks ``s_0 … s_{P−1}`` and ``r_i = d(s_i, {s_0 … s_{i−1}})``, the radii are
non-increasing, every pair of picks is at least ``r_{P−1}`` apart, and every unpicked entry lies
within the cover radius ``R = max_x d(x, picks) ≤ r_{P−1}`` of a pick. Headings are left out:
for these smooth 0.5 s-spaced paths they follow the positions, and metres stay readable.

The start is drawn from a per-scene generator seeded by ``(seed, scene_token)`` through BLAKE2b,
so a scene's picks do not depend on which other scenes ran, in which order, or on which worker.
"""

from __future__ import annotations

import hashlib

import numpy as np

from clear_data.errors import ShapeError


def mean_waypoint_distance(poses: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """poses (F, T, ≥2), ref (T, ≥2) or (F, T, ≥2) → (F,) mean over T of the (x, y) distance, m."""
    dx = poses[..., 0] - ref[..., 0]  # (F, T)
    dy = poses[..., 1] - ref[..., 1]
    return np.sqrt(dx * dx + dy * dy).mean(axis=-1)  # (F,); sqrt: np.hypot is ~8x slower here


def scene_rng(seed: int, scene_token: str) -> np.random.Generator:
    digest = hashlib.blake2b(f"positives:{seed}:{scene_token}".encode(), digest_size=16).digest()
    return np.random.default_rng(int.from_bytes(digest, "big"))


def farthest_point_sampling(poses: np.ndarray, k: int, start: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Up to ``k`` rows of ``poses`` (F, T, 3) by FPS from row ``start``.

    Returns picks (k',) int64 in selection order, their radii (k',) (NaN for the start) and the
    cover radius (0 when every row was picked). Ties go to the lowest row; exact duplicates of a
    pick are never picked again, so k' < k only when fewer than k distinct rows exist.
    """
    f = poses.shape[0]
    if poses.ndim != 3 or f == 0:
        raise ShapeError(f"farthest-point sampling: need (F >= 1, T, 3) poses, got {poses.shape}")
    if not 0 <= start < f:
        raise ShapeError(f"farthest-point sampling: start {start} outside 0..{f - 1}")
    xy = np.ascontiguousarray(np.moveaxis(poses[..., :2], -1, 0))  # (2, F, T): contiguous rows per pick
    picks = [start]
    radii = [np.nan]
    nearest = _distance_to_row(xy, start)  # (F,) distance to the nearest pick
    while len(picks) < k:  # ≤ P iterations, each vectorised over all F rows
        best = int(np.argmax(nearest))
        if nearest[best] <= 0.0:
            break
        picks.append(best)
        radii.append(float(nearest[best]))
        np.minimum(nearest, _distance_to_row(xy, best), out=nearest)
    return np.asarray(picks, dtype=np.int64), np.asarray(radii, dtype=np.float64), float(nearest.max())


def _distance_to_row(xy: np.ndarray, row: int) -> np.ndarray:
    """(2, F, T) → (F,) mean waypoint distance to row ``row``; the same arithmetic as mean_waypoint_distance."""
    dx = xy[0] - xy[0, row]  # (F, T)
    dy = xy[1] - xy[1, row]
    return np.sqrt(dx * dx + dy * dy).mean(axis=-1)
