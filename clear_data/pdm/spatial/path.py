"""PDM paths (centreline and proposal paths) with NAVSIM's ``PDMPath`` float semantics (spec §2.5).

Interpolation reproduces SciPy ``interp1d(kind="linear")`` bit for bit (searchsorted left,
index clipped to [1, K-1], ``slope·(x − x_lo) + y_lo``), because PDM-Closed poses and the GT
observation are built from it and later compared against polygon edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.errors import ShapeError
from clear_data.geometry import wrap


def interp_linear(x: np.ndarray, y: np.ndarray, x_new) -> np.ndarray:
    """SciPy ``interp1d(x, y, axis=0)(x_new)`` for sorted ``x`` (K,), ``y`` (K, D); no bounds check.  → (..., D)"""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x_new = np.asarray(x_new, dtype=np.float64)
    flat = x_new.reshape(-1)  # (M,)
    hi = np.clip(np.searchsorted(x, flat), 1, len(x) - 1)
    lo = hi - 1
    x_lo = x[lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (y[hi] - y[lo]) / (x[hi] - x_lo)[:, None]  # (M, D)
    out = slope * (flat - x_lo)[:, None] + y[lo]
    return out.reshape(x_new.shape + y.shape[1:])


def path_progress(xy: np.ndarray) -> np.ndarray:
    """Cumulative arc length (K,) of (K, 2) vertices, as ``pdm_geometry_utils.calculate_progress``."""
    diff = np.stack([np.diff(xy[:, 0]), np.diff(xy[:, 1])], axis=0)  # (2, K-1)
    return np.cumsum(np.append(0.0, np.linalg.norm(diff, axis=0)), dtype=np.float64)


def _point_to_segment(px, py, ax, ay, bx, by) -> np.ndarray:
    """GEOS ``Distance::pointToSegment``, same float operations."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ex, ey = bx - ax, by - ay
        len2 = ex * ex + ey * ey
        r = ((px - ax) * ex + (py - ay) * ey) / len2
        s = ((ay - py) * ex - (ax - px) * ey) / len2
        d_a = np.sqrt((px - ax) * (px - ax) + (py - ay) * (py - ay))
        d_b = np.sqrt((px - bx) * (px - bx) + (py - by) * (py - by))
        out = np.abs(s) * np.sqrt(len2)
    out = np.where(r <= 0.0, d_a, np.where(r >= 1.0, d_b, out))
    return np.where((ax == bx) & (ay == by), d_a, out)


def _candidate_segments(vertices: np.ndarray, points: np.ndarray, chunk: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """(point, segment) pairs that include every segment at minimum distance from each point.

    Segments are grouped in chunks of ``chunk`` with a bounding circle (centre c, radius r): a
    chunk's segments lie between ‖p − c‖ − r and ‖p − c‖ + r from p, so a chunk whose lower bound
    exceeds the smallest upper bound cannot hold the minimum.
    """
    S = len(vertices) - 1
    n_chunks = -(-S // chunk)
    rows = np.minimum(np.arange(n_chunks)[:, None] * chunk + np.arange(chunk + 1)[None], S)  # (C, chunk+1) vertex rows
    cv = vertices[rows]
    center = 0.5 * (cv.min(axis=1) + cv.max(axis=1))  # (C, 2)
    radius = np.sqrt(((cv - center[:, None]) ** 2).sum(axis=-1)).max(axis=1) * (1 + 1e-12) + 1e-9  # (C,)
    dx = points[:, None, 0] - center[None, :, 0]  # (M, C)
    dy = points[:, None, 1] - center[None, :, 1]
    d = np.sqrt(dx * dx + dy * dy)
    upper = (d + radius).min(axis=1)  # (M,)
    keep = d - radius <= (upper * (1 + 1e-12) + 1e-9)[:, None]
    pt, ch = np.unravel_index(np.flatnonzero(keep), keep.shape)  # = np.nonzero, 2x faster
    seg = ch[:, None] * chunk + np.arange(chunk)[None]  # (Q, chunk)
    keep = seg < S
    return np.broadcast_to(pt[:, None], seg.shape)[keep], seg[keep]


_NEAREST = 8  # candidate segments per point from the k-d tree
_TREE_POINTS = 512  # query points from which the k-d tree pays


def _nearest_segments(vertices: np.ndarray, points: np.ndarray, k: int = _NEAREST) -> tuple[np.ndarray, np.ndarray]:
    """(point, segment) pairs, grouped by point with segments ascending, holding every segment at minimum distance.

    Candidates are the k segments with the nearest midpoints. The nearest midpoint's distance U
    bounds the minimum distance, and a segment within U of p has its midpoint within U + H (H the
    longest half segment); so when the k-th midpoint is farther than U + H, the k hold them all.
    The other points take the exhaustive chunk search.
    """
    from scipy.spatial import cKDTree

    a, b = vertices[:-1], vertices[1:]
    S = len(a)
    k = min(k, S)
    half = 0.5 * np.sqrt((b[:, 0] - a[:, 0]) ** 2 + (b[:, 1] - a[:, 1]) ** 2)
    finite = np.flatnonzero(np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]))  # NaN / inf: the chunk search
    d, seg = cKDTree(0.5 * (a + b)).query(points[finite], k=k)  # (F, k) ascending distance
    d, seg = d.reshape(len(finite), k), seg.reshape(len(finite), k)
    reach = (d[:, 0] + half.max()) * (1 + 1e-9) + 1e-9
    complete = np.full(len(finite), True) if k == S else d[:, -1] > reach
    pt = np.repeat(finite[complete], k)
    seg = np.sort(seg[complete], axis=1).reshape(-1)
    todo = np.ones(len(points), dtype=bool)
    todo[finite[complete]] = False
    rest = np.flatnonzero(todo)
    if len(rest):
        r_pt, r_seg = _candidate_segments(vertices, points[rest])
        order = np.argsort(np.concatenate([pt, rest[r_pt]]), kind="stable")  # both grouped: merging keeps segment order
        pt, seg = np.concatenate([pt, rest[r_pt]])[order], np.concatenate([seg, r_seg])[order]
    return pt, seg


def _unique_points(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of (M, 2) points and the index of each row's copy (a sort; ``np.unique`` hashes, slowly)."""
    order = np.lexsort((points[:, 1], points[:, 0]))
    p = points[order]
    new = np.r_[True, (p[1:, 0] != p[:-1, 0]) | (p[1:, 1] != p[:-1, 1])]
    back = np.empty(len(points), dtype=np.int64)
    back[order] = np.cumsum(new) - 1
    return p[new], back


def locate_points(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """GEOS ``LengthIndexOfPoint::indexOf`` (shapely ``line_locate_point``) for many points.  (K, 2), (M, 2) → (M,)

    GEOS scans every segment and keeps the first with strictly smaller distance; we evaluate the
    same float expressions on the few segments that can hold the minimum.
    """
    points, back = _unique_points(np.asarray(points, dtype=np.float64))  # deduplicated: proposals share their first state
    a, b = vertices[:-1], vertices[1:]  # (S, 2) segments
    seg_len = np.sqrt((b[:, 0] - a[:, 0]) * (b[:, 0] - a[:, 0]) + (b[:, 1] - a[:, 1]) * (b[:, 1] - a[:, 1]))
    start = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])  # running sum, as GEOS accumulates it
    # many points: a k-d tree of segment midpoints; few: the chunk search (the tree costs ~1 ms to build)
    pt, seg = (_nearest_segments if len(points) > _TREE_POINTS else _candidate_segments)(vertices, points)
    px, py = points[pt, 0], points[pt, 1]
    ax, ay, bx, by = a[seg, 0], a[seg, 1], b[seg, 0], b[seg, 1]
    dist = _point_to_segment(px, py, ax, ay, bx, by)
    with np.errstate(invalid="ignore", divide="ignore"):  # LineSegment::projectionFactor
        ex, ey = bx - ax, by - ay
        factor = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
    factor = np.where((px == ax) & (py == ay), 0.0, np.where((px == bx) & (py == by), 1.0, factor))
    measure = np.where(factor <= 0.0, start[seg], np.where(factor <= 1.0, start[seg] + factor * seg_len[seg],
                                                           start[seg] + seg_len[seg]))
    # pairs come grouped by point with segments ascending: the first minimum per point is GEOS's pick
    starts = np.flatnonzero(np.r_[True, pt[1:] != pt[:-1]])
    at_min = np.flatnonzero(dist == np.minimum.reduceat(dist, starts)[np.cumsum(np.r_[True, pt[1:] != pt[:-1]]) - 1])
    first = at_min[np.r_[True, pt[at_min][1:] != pt[at_min][:-1]]]
    out = np.full(len(points), np.nan)
    out[pt[first]] = measure[first]
    return out[back]


@dataclass(frozen=True)
class PDMPath:
    """A discrete path of (x, y, heading) vertices; duplicates (lane junctions) are kept."""

    poses: np.ndarray  # (K, 3) discrete path as given (raw headings)
    states: np.ndarray  # (K, 3) x, y, np.unwrap(heading)
    progress: np.ndarray  # (K,) cumulative arc length
    linestring: shapely.LineString

    @classmethod
    def from_poses(cls, poses) -> PDMPath:
        poses = np.array(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2 or not np.isfinite(poses).all():
            raise ShapeError(f"PDMPath: expected finite (K ≥ 2, 3) poses, got {poses.shape}")
        states = poses.copy()
        states[:, 2] = np.unwrap(states[:, 2], axis=0)
        return cls(poses, states, path_progress(states[:, :2]), shapely.linestrings(states[:, :2]))

    @property
    def length(self) -> float:
        return float(self.progress[-1])

    def interpolate(self, distances) -> np.ndarray:
        """(x, y, heading) at arc lengths clipped to [1e-5, length]; heading wrapped, NaN → 0.  (...) → (..., 3)"""
        d = np.clip(np.asarray(distances, dtype=np.float64), 1e-5, self.progress[-1])
        out = interp_linear(self.progress, self.states, d)
        out[..., 2] = wrap(out[..., 2])
        out[np.isnan(out)] = 0.0
        return out

    def project(self, points) -> np.ndarray:
        """Arc length of the closest point (shapely ``line_locate_point``; saturates at both ends).  (..., 2) → (...)"""
        points = np.asarray(points, dtype=np.float64)
        return locate_points(self.states[:, :2], points.reshape(-1, 2)).reshape(points.shape[:-1])

    def substring(self, start: float, end: float) -> shapely.LineString:
        """Vertices with start ≤ progress ≤ end when there are ≥ 2 of them, else ``shapely.ops.substring``."""
        start = float(np.clip(start, 0.0, self.progress[-1]))
        end = float(np.clip(end, 0.0, self.progress[-1]))
        keep = (start <= self.progress) & (self.progress <= end)
        if keep.sum() > 1:
            return shapely.LineString(self.states[keep, :2])
        from shapely.ops import substring

        return substring(self.linestring, start, end)

    def parallel(self, offset: float) -> PDMPath:
        """The path shifted laterally by ``offset`` m (positive = left), per raw vertex heading (spec §2.5)."""
        h = self.poses[:, 2]
        theta = h + np.pi / 2
        moved = np.column_stack([self.poses[:, 0] + np.cos(theta) * offset, self.poses[:, 1] + np.sin(theta) * offset, h])
        return PDMPath.from_poses(moved)
