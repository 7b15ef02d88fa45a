"""Batched rectangle-overlap predicates with shapely ``intersects`` semantics (touching counts).

A separating-axis test on (centre, heading cos/sin, half extents) decides every pair whose
separation is clearly non-zero. The shapes GEOS sees are the float corner polygons, which sit
within ~1e-9 m of the ideal rectangles (UTM magnitudes), so pairs within ``TOLERANCE`` of
touching are handed to shapely with those exact polygons: the verdict is always GEOS's.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely

TOLERANCE = 1e-6  # m; ≫ corner rounding (~1e-9 m), ≪ any real gap


def _decide(sep: np.ndarray, exact) -> np.ndarray:
    hit = sep < -TOLERANCE
    unsure = ~(hit | (sep > TOLERANCE))  # includes NaN (degenerate boxes)
    if unsure.any():
        hit[unsure] = exact(np.flatnonzero(unsure))
    return hit


def rects_intersect(ax, ay, cos_a, sin_a, la, wa, bx, by, cos_b, sin_b, lb, wb,
                    quads: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Rectangles a and b: centres (K,), heading cos / sin (K,), half length / width (K,) or scalar.

    ``quads(k)`` returns the exact corner polygons (k, 4, 2) of a and b for the near-touching pairs k.  → (K,) bool
    """
    if len(ax) == 0:
        return np.zeros(0, dtype=bool)
    cc = np.abs(cos_a * cos_b + sin_a * sin_b)  # |ua·ub| = |va·vb|
    cs = np.abs(sin_a * cos_b - cos_a * sin_b)  # |ua·vb| = |va·ub|
    dx, dy = bx - ax, by - ay
    sep = np.abs(dx * cos_a + dy * sin_a) - (la + lb * cc + wb * cs)  # axis ua
    sep = np.maximum(sep, np.abs(dy * cos_a - dx * sin_a) - (wa + lb * cs + wb * cc))  # va
    sep = np.maximum(sep, np.abs(dx * cos_b + dy * sin_b) - (lb + la * cc + wa * cs))  # ub
    sep = np.maximum(sep, np.abs(dy * cos_b - dx * sin_b) - (wb + la * cs + wa * cc))  # vb
    return _decide(sep, lambda k: shapely.intersects(*(_polygons(q) for q in quads(k))))


def front_edge_intersects(ax, ay, cos_a, sin_a, la: float, wa: float, bx, by, cos_b, sin_b, lb, wb,
                          shapes: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Does the front edge (centre + la·ua, half width wa) of rectangle a meet rectangle b?

    ``shapes(k)`` returns the exact edge end points (k, 2, 2) (FL, FR) and b's corners (k, 4, 2).  → (K,) bool
    """
    if len(ax) == 0:
        return np.zeros(0, dtype=bool)
    cc = np.abs(cos_a * cos_b + sin_a * sin_b)
    cs = np.abs(sin_a * cos_b - cos_a * sin_b)
    dx = bx - (ax + la * cos_a)
    dy = by - (ay + la * sin_a)
    sep = np.abs(dx * cos_a + dy * sin_a) - (lb * cc + wb * cs)  # segment normal ua
    sep = np.maximum(sep, np.abs(dx * cos_b + dy * sin_b) - (lb + wa * cs))  # ub
    sep = np.maximum(sep, np.abs(dy * cos_b - dx * sin_b) - (wb + wa * cc))  # vb

    def exact(k):
        edge, quad = shapes(k)
        return shapely.intersects(shapely.linestrings(edge), _polygons(quad))

    return _decide(sep, exact)


def _polygons(quads: np.ndarray) -> np.ndarray:
    """Closed rings FL, RL, RR, FR, FL as shapely polygons.  (K, 4, 2) → (K,)"""
    return shapely.polygons(np.concatenate([quads, quads[:, :1]], axis=1))
