"""Lane keeping (LK, epdms-v2.md §4.5): no 2 s of continuous deviation > 0.5 m from the centreline.

Steps with the ego centre inside an intersection are skipped: they neither count nor reset the
run, so a deviation that continues through an intersection still adds up on both sides.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree

from clear_data.pdm.metrics.footprint import CENTER


def beyond_line(points: np.ndarray, line: shapely.LineString, limit: float, margin: float = 1e-9) -> np.ndarray:
    """``Point.distance(line) > limit`` for many points, exact.  (..., 2) → (...) bool

    The distance to the nearest vertex ``d_v`` brackets the line distance d:
    sqrt(d_v² − h²) ≤ d ≤ d_v with h half the longest segment. Only points whose bracket
    straddles the limit (within ``margin``) are settled by shapely itself.
    """
    points = np.asarray(points, dtype=np.float64)
    flat = points.reshape(-1, 2)
    vertices = shapely.get_coordinates(line)
    half = 0.5 * float(np.max(np.hypot(*np.diff(vertices, axis=0).T))) if len(vertices) > 1 else 0.0
    d_vertex, _ = cKDTree(vertices).query(flat)  # (M,)
    lower = np.sqrt(np.maximum(d_vertex * d_vertex - half * half, 0.0))
    out = lower > limit + margin
    unsure = ~out & (d_vertex > limit - margin)
    if unsure.any():
        out[unsure] = shapely.distance(shapely.points(flat[unsure]), line) > limit
    return out.reshape(points.shape[:-1])


def longest_run(exceeds: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """Longest run of ``exceeds`` per row, ``skip`` steps neither counting nor breaking it.  (N, T) → (N,) int

    Counted steps are numbered k = 1, 2, … in order; at a counted step that exceeds, the run is
    k minus the number of the last counted step that did not.
    """
    counted = ~skip
    k = np.cumsum(counted, axis=1)  # (N, T)
    last_reset = np.maximum.accumulate(np.where(counted & ~exceeds, k, 0), axis=1)
    run = np.where(counted & exceeds, k - last_reset, 0)
    return run.max(axis=1, initial=0)


def lane_keeping(coords: np.ndarray, center_in_intersection: np.ndarray, centerline: shapely.LineString,
                 deviation_limit_m: float = 0.5, horizon_window_s: float = 2.0, interval_s: float = 0.1) -> np.ndarray:
    """LK per proposal.  coords (N, T, 5, 2), center_in_intersection (N, T) bool → (N,) 1.0 / 0.0"""
    required = int(np.ceil(horizon_window_s / interval_s))
    exceeds = beyond_line(coords[:, :, CENTER], centerline, deviation_limit_m)  # (N, T)
    return np.where(longest_run(exceeds, center_in_intersection) >= required, 0.0, 1.0)
