"""Lane keeping (LK, epdms-v2.md §4.5): no 2 s of continuous deviation > 0.5 m from the centreline.

Steps with the ego centre inside an intersection are skipped: they neither count nor reset the
run, so a deviation that continues through an intersection still adds up on both sides.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import cKDTree

from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch, never_failed
from clear_data.pdm.scoring.footprint import CENTER
from clear_data.pdm.spatial.path import _point_to_segment

NEAR_VERTICES = 6  # vertices fetched per undecided point; fewer than needed → shapely decides


def beyond_line(points: np.ndarray, line: shapely.LineString, limit: float) -> np.ndarray:
    """``Point.distance(line) > limit`` for many points, exact.  (..., 2) → (...) bool

    With h half the longest segment, the distance to the nearest vertex ``d_v`` brackets the
    line distance d: sqrt(d_v² − h²) ≤ d ≤ d_v. Points the bracket cannot settle get the
    GEOS point-to-segment distance (same float operations) over the segments touching their
    nearest vertices: the closest point's segment has an end within d_v + h, so when the
    ``NEAR_VERTICES``-th nearest vertex lies farther, the minimum is exact; otherwise, and at
    the limit itself, shapely decides.
    """
    points = np.asarray(points, dtype=np.float64)
    flat = points.reshape(-1, 2)
    vertices = shapely.get_coordinates(line)  # (K, 2)
    K = len(vertices)
    half = 0.5 * float(np.max(np.hypot(*np.diff(vertices, axis=0).T))) if K > 1 else 0.0
    tree = cKDTree(vertices)
    sure_beyond = float(np.sqrt(limit * limit + half * half)) * (1 + 1e-12) + 1e-9  # d_v above this: d > limit
    d_vertex, _ = tree.query(flat, distance_upper_bound=sure_beyond)  # (M,) inf when no vertex that close
    out = d_vertex > sure_beyond
    unsure = np.flatnonzero(~out & (d_vertex > limit))  # d_v ≤ limit: d ≤ d_v, not beyond
    if len(unsure):
        k = min(NEAR_VERTICES, K)
        d_near, near = tree.query(flat[unsure], k=k)  # (U, k)
        d_near, near = d_near.reshape(len(unsure), k), near.reshape(len(unsure), k)
        seg = np.concatenate([np.maximum(near - 1, 0), np.minimum(near, K - 2)], axis=1)  # (U, 2k) segments at each vertex
        p = flat[unsure][:, None, :]
        a, b = vertices[seg], vertices[seg + 1]  # (U, 2k, 2)
        d = _point_to_segment(p[..., 0], p[..., 1], a[..., 0], a[..., 1], b[..., 0], b[..., 1]).min(axis=1)  # (U,)
        complete = (k == K) | (d_near[:, -1] > d_vertex[unsure] + half)
        settled = complete & (d != limit)
        out[unsure[settled]] = d[settled] > limit
        rest = unsure[~settled]
        if len(rest):
            out[rest] = shapely.distance(shapely.points(flat[rest]), line) > limit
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


def lane_keeping(batch: SimulatedBatch) -> MetricResult:
    """LK: 0 if the centre stays beyond the lateral limit for the horizon window (intersections skipped), else 1."""
    scorer = batch.scorer
    required = int(np.ceil(scorer.lane_keeping_horizon_window_s / batch.sampling.interval_s))
    exceeds = beyond_line(batch.footprint.coords[:, :, CENTER], batch.context.centerline.linestring,
                          scorer.lane_keeping_deviation_limit_m)  # (N, T)
    return never_failed(np.where(longest_run(exceeds, batch.center_in_intersection) >= required, 0.0, 1.0))
