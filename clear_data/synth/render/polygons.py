"""Flat coloured polygons in map-local metres, packed into one struct of arrays.

Why packed: a map has thousands of surface pieces (roadblocks, dashes, crosswalk stripes, kerb
faces). Keeping their vertices in one (V, 3) array lets every frame transform, cull and classify
all of them with a handful of numpy calls; only the drawing itself loops over polygons.

Long ribbons the renderer builds itself (lane lines, kerb faces) come in TILE-long pieces, so
most pieces are dropped by a bounding-circle test or need no clipping. Cutting the map's own
shapely polygons the same way was measured not to pay (0.4 s more per map for < 1 ms per image).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.errors import ShapeError

TILE = 25.0  # m: long ribbons are cut into pieces of at most this length


@dataclass(frozen=True)
class PolygonSet:
    """Polygon p is ``vertices[offsets[p]:offsets[p + 1]]``, filled with ``colours[p]``; the set is drawn
    in index order (a later polygon covers an earlier one) and p only within ``reach[p]`` of the camera."""

    vertices: np.ndarray  # (V, 3) float64, map-local metres
    offsets: np.ndarray  # (P + 1,) int64
    colours: np.ndarray  # (P, 3) uint8
    centres: np.ndarray  # (P, 2) centre of each polygon's bounding circle
    radii: np.ndarray  # (P,) its radius
    heights: np.ndarray  # (P, 2) lowest and highest z of each polygon
    reach: np.ndarray  # (P,) m: not drawn when farther from the camera than this

    def __post_init__(self) -> None:
        p = len(self.offsets) - 1
        if self.colours.shape != (p, 3) or self.centres.shape != (p, 2) or self.radii.shape != (p,) \
                or self.heights.shape != (p, 2) or self.reach.shape != (p,) or self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ShapeError(f"PolygonSet: inconsistent shapes for {p} polygons: colours {self.colours.shape}, "
                             f"centres {self.centres.shape}, vertices {self.vertices.shape}")
        if p and (np.diff(self.offsets) < 3).any():
            raise ShapeError("PolygonSet: every polygon needs at least 3 vertices")

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def take(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and offsets of polygons ``keep`` (P',) only.  → (V', 3), (P' + 1,)"""
        lengths = np.diff(self.offsets)[keep]  # (P',)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        index = np.repeat(self.offsets[keep] - offsets[:-1], lengths) + np.arange(offsets[-1])
        return self.vertices[index], offsets


class PolygonBuilder:
    """Collects rings (K, 2) or (K, 3) in draw order."""

    def __init__(self) -> None:
        self._rings: list[np.ndarray] = []
        self._colours: list[tuple[int, int, int]] = []
        self._reach: list[float] = []

    def add(self, ring: np.ndarray, colour, z: float = 0.0, reach: float = np.inf) -> None:
        ring = np.asarray(ring, dtype=np.float64)
        if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
            ring = ring[:-1]  # shapely closes its rings
        if len(ring) < 3:
            return
        if ring.shape[1] == 2:
            ring = np.column_stack([ring, np.full(len(ring), z)])
        self._rings.append(ring)
        self._colours.append(tuple(int(c) for c in colour))
        self._reach.append(float(reach))

    def add_shape(self, geometry, colour, z: float = 0.0, reach: float = np.inf) -> None:
        """Exterior ring(s) of a shapely Polygon / MultiPolygon (the synthetic maps have no holes)."""
        for part in getattr(geometry, "geoms", [geometry]):
            if isinstance(part, shapely.Polygon) and not part.is_empty:
                self.add(np.asarray(part.exterior.coords), colour, z, reach)

    def build(self) -> PolygonSet:
        if not self._rings:
            return PolygonSet(np.zeros((0, 3)), np.zeros(1, dtype=np.int64), np.zeros((0, 3), np.uint8),
                              np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0))
        lo = np.array([r[:, :2].min(axis=0) for r in self._rings])  # (P, 2)
        hi = np.array([r[:, :2].max(axis=0) for r in self._rings])
        return PolygonSet(
            vertices=np.concatenate(self._rings),
            offsets=np.concatenate([[0], np.cumsum([len(r) for r in self._rings])]).astype(np.int64),
            colours=np.array(self._colours, dtype=np.uint8),
            centres=(lo + hi) / 2, radii=np.hypot(*((hi - lo) / 2).T),
            heights=np.array([[r[:, 2].min(), r[:, 2].max()] for r in self._rings]), reach=np.array(self._reach),
        )


def spans(s0: float, s1: float, size: float = TILE) -> list[tuple[float, float]]:
    """[s0, s1] cut into consecutive pieces of at most ``size``."""
    n = max(1, int(np.ceil((s1 - s0) / size)))
    edges = np.linspace(s0, s1, n + 1)
    return list(zip(edges[:-1].tolist(), edges[1:].tolist()))


def ribbon(ref, q0, q1, s: np.ndarray) -> np.ndarray:
    """Ring between lateral offsets q0 and q1 (scalars or per station) of a RefLine over stations s (K,). → (2K, 2)"""
    s = np.asarray(s, dtype=np.float64)
    a = ref.offset(np.broadcast_to(np.asarray(q0, dtype=np.float64), s.shape), s)
    b = ref.offset(np.broadcast_to(np.asarray(q1, dtype=np.float64), s.shape), s)
    return np.concatenate([a, b[::-1]])


def stations(s0: float, s1: float, step: float = 1.0) -> np.ndarray:
    """Stations from s0 to s1 at most ``step`` apart, both ends included."""
    return np.linspace(s0, s1, max(2, int(np.ceil(abs(s1 - s0) / step)) + 1))
