"""Polygon clipping against the view frustum, in camera coordinates.

Why: a polygon that reaches behind the camera has vertices with z ≤ 0, whose perspective
division flips them to the far side of the image ("wrap-around"). Clipping every polygon to the
near plane (and, to keep pixel coordinates small, to the four side planes) before projecting
removes that. Sutherland–Hodgman against one plane at a time keeps a concave polygon's area
exact (it may add zero-width bridges along the plane, which a fill does not see).

``classify`` does the cheap part for many polygons at once: polygons wholly inside need no
clipping, polygons wholly outside one plane are dropped, only the rest go through ``clip_polygon``.
"""

from __future__ import annotations

import numpy as np


def clip_polygon(points: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """The part of a polygon (K, 3) on the kept side of every plane (P, 4).  → (M, 3), M = 0 if none."""
    for plane in planes:
        if len(points) < 3:
            return points[:0]
        d = points @ plane[:3] + plane[3]  # (K,)
        inside = d >= 0.0
        if inside.all():
            continue
        if not inside.any():
            return points[:0]
        nxt = np.concatenate([points[1:], points[:1]])  # (K, 3) end of each edge
        d_next = np.concatenate([d[1:], d[:1]])
        crossing = inside != (d_next >= 0.0)  # (K,) edge i → i+1 crosses the plane
        t = np.where(crossing, d / np.where(crossing, d - d_next, 1.0), 0.0)
        both = np.empty((len(points), 2, 3))
        both[:, 0] = points
        both[:, 1] = points + t[:, None] * (nxt - points)  # crossing point of edge i
        keep = np.empty((len(points), 2), dtype=bool)
        keep[:, 0], keep[:, 1] = inside, crossing
        points = both.reshape(-1, 3)[keep.ravel()]  # edge i emits its start (if kept), then its crossing (if any)
    return points if len(points) >= 3 else points[:0]


def classify(vertices: np.ndarray, offsets: np.ndarray, planes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per polygon (vertices[offsets[p]:offsets[p+1]], all non-empty): (wholly inside every plane,
    wholly outside some plane).  vertices (V, 3), offsets (P + 1,), planes (Q, 4) → (P,), (P,) bool
    """
    if len(offsets) < 2:
        empty = np.zeros(0, dtype=bool)
        return empty, empty
    d = vertices @ planes[:, :3].T + planes[:, 3]  # (V, Q)
    starts = offsets[:-1]
    lo = np.minimum.reduceat(d, starts, axis=0)  # (P, Q)
    hi = np.maximum.reduceat(d, starts, axis=0)
    return (lo >= 0.0).all(axis=1), (hi < 0.0).any(axis=1)
