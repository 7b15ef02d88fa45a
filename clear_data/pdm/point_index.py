"""Exact, fast "which polygons strictly contain this point" for hundreds of thousands of points.

A pool asks about ~400k footprint points per scene, and the answer must be shapely's
``contains_xy`` (strict interior) bit for bit. Built once per scene, the index classifies a
fine grid: for each polygon a cell is

* *inside*: the closed cell lies in the polygon's interior;
* *outside*: it lies in the exterior (stored as nothing);
* *boundary*: an edge passes within ``MARGIN`` of the cell. Boundary cells crossed by exactly
  one edge that runs through the whole cell are *line* cells: there the answer is the side of
  that edge, decided in float when the point is farther than 1 nm from it. Everything else
  (vertices, several edges, near-the-edge points, invalid polygons) goes to shapely itself.

A lookup is one gather; the float side test covers most boundary points; shapely settles the
rest, so every answer is the exact GEOS answer. Membership comes back as a bitmask per point,
``(M, W)`` uint64 with bit p % 64 of word p // 64 for polygon p.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.errors import ShapeError

MARGIN = 1e-6  # m; ≫ rounding of UTM coordinates (~5e-10 m), ≪ any real distance
_ORIGIN_JITTER = 0.3713  # in cells: keeps grid lines off the round coordinates map edges often sit on
_SIDE_TOLERANCE = 1e-9  # m: closer to a line cell's edge than this, shapely decides
_PARAM_EPS = 1e-9


@dataclass(frozen=True)
class PointIndex:
    """Grid classification of polygons; build with ``index_polygons``."""

    polygons: np.ndarray  # (P,) prepared copies
    bounds: np.ndarray  # (P, 4) minx, miny, maxx, maxy
    origin: np.ndarray  # (2,) lower-left corner of cell (0, 0)
    cell: float  # m
    shape: tuple[int, int]  # (ny, nx)
    table: np.ndarray  # (ny·nx, 2W) uint64: words [0, W) inside bits, [W, 2W) boundary bits
    entry_start: np.ndarray  # (ny·nx + 1,) int64: boundary entries of cell c are [start[c], start[c+1])
    entry_polygon: np.ndarray  # (E,) int64
    entry_line: np.ndarray  # (E, 4) line cells: a point (x, y) of the edge and the unit normal into the
    #                          polygon (nx, ny); NaN for cells shapely decides

    @property
    def num_words(self) -> int:
        return self.table.shape[1] // 2


def polygon_bits(selected: np.ndarray, num_words: int) -> np.ndarray:
    """Pack (..., P) bool selections into (..., W) uint64 words (bit p % 64 of word p // 64)."""
    selected = np.asarray(selected, dtype=bool)
    bits = np.zeros(selected.shape[:-1] + (num_words * 64,), dtype=np.uint8)
    bits[..., : selected.shape[-1]] = selected
    return np.packbits(bits, axis=-1, bitorder="little").view(np.uint64)


def _ring_segments(polygon) -> tuple[np.ndarray, np.ndarray]:
    """(S, 4) edges of every ring (exterior and holes) and whether the interior is on their left."""
    out, left = [], []
    for part in shapely.get_parts(polygon):
        for k, ring in enumerate(shapely.get_rings(part)):
            xy = shapely.get_coordinates(ring)
            out.append(np.column_stack([xy[:-1], xy[1:]]))
            left.append(np.full(len(xy) - 1, bool(shapely.is_ccw(ring)) == (k == 0)))  # CCW shell, CW hole: left
    if not out:
        return np.zeros((0, 4)), np.zeros(0, dtype=bool)
    return np.concatenate(out), np.concatenate(left)


def _boundary_marks(segments: np.ndarray, origin: np.ndarray, cell: float, lo: np.ndarray, shape: tuple[int, int]):
    """(local cell, segment) pairs for every cell within MARGIN of a segment (with repeats).

    Segments are cut into pieces shorter than a cell, so each piece's margin-padded bounding box
    spans at most 2 × 2 cells; marking those boxes covers the boundary. Indices are clipped to the
    raster: extra marks only cost exact tests, never correctness.
    """
    a, b = segments[:, :2], segments[:, 2:]
    pieces = np.maximum(np.ceil(np.hypot(*(b - a).T) / (0.99 * cell)), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(segments)), pieces)
    j = np.arange(len(seg)) - (np.cumsum(pieces) - pieces)[seg]
    d = (b - a)[seg]
    p0 = a[seg] + d * (j / pieces[seg])[:, None]  # (Q, 2)
    p1 = a[seg] + d * ((j + 1) / pieces[seg])[:, None]
    top = np.array([shape[1] - 1, shape[0] - 1])
    lo_idx = np.clip(np.floor((np.minimum(p0, p1) - MARGIN - origin) / cell).astype(np.int64) - lo, 0, top)  # (Q, 2)
    hi_idx = np.clip(np.floor((np.maximum(p0, p1) + MARGIN - origin) / cell).astype(np.int64) - lo, 0, top)
    cells = [iy * shape[1] + ix for ix in (lo_idx[:, 0], hi_idx[:, 0]) for iy in (lo_idx[:, 1], hi_idx[:, 1])]
    return np.concatenate(cells), np.tile(seg, 4)


def _free_runs(edge: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of non-boundary cells along each row: (row, first column, last column), each (R,).

    Work is proportional to the boundary cells, not to the (often mostly empty) bounding box.
    """
    h, w = edge.shape
    er, ec = np.nonzero(edge)  # row-major
    first = np.r_[True, er[1:] != er[:-1]] if len(er) else np.zeros(0, dtype=bool)
    last = np.r_[er[1:] != er[:-1], True] if len(er) else np.zeros(0, dtype=bool)
    gap = ~last[:-1] & (ec[1:] > ec[:-1] + 1)  # between consecutive boundary cells of one row
    lead = first & (ec > 0)
    trail = last & (ec < w - 1)
    empty = np.flatnonzero(np.bincount(er, minlength=h) == 0)  # rows without boundary cells: one full run
    rows = np.concatenate([er[:-1][gap], er[lead], er[trail], empty])
    c0 = np.concatenate([ec[:-1][gap] + 1, np.zeros(lead.sum(), np.int64), ec[trail] + 1, np.zeros(len(empty), np.int64)])
    c1 = np.concatenate([ec[1:][gap] - 1, ec[lead] - 1, np.full(trail.sum(), w - 1), np.full(len(empty), w - 1)])
    return rows, c0, c1


def _chord_params(seg: np.ndarray, x0, y0, x1, y1) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [enter, exit] of the segments' lines inside boxes (empty: enter > exit)."""
    ax, ay = seg[:, 0], seg[:, 1]
    dx, dy = seg[:, 2] - ax, seg[:, 3] - ay
    enter = np.full(len(seg), -np.inf)
    exit_ = np.full(len(seg), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for d, a, lo, hi in ((dx, ax, x0, x1), (dy, ay, y0, y1)):
            t_lo, t_hi = (lo - a) / d, (hi - a) / d
            moving = d != 0
            enter = np.where(moving, np.maximum(enter, np.minimum(t_lo, t_hi)), np.where((a >= lo) & (a <= hi), enter, np.inf))
            exit_ = np.where(moving, np.minimum(exit_, np.maximum(t_lo, t_hi)), np.where((a >= lo) & (a <= hi), exit_, -np.inf))
    return enter, exit_


def _classify_polygon(polygon, segments: np.ndarray, origin: np.ndarray, cell: float, lo: np.ndarray,
                      shape: tuple[int, int], valid: bool):
    """One polygon's local raster → inside cells, boundary cells and their line segment (-1: shapely)."""
    h, w = shape
    marked, seg = _boundary_marks(segments, origin, cell, lo, shape)
    edge = np.zeros(h * w, dtype=bool)
    edge[marked] = True
    rows, c0, c1 = _free_runs(edge.reshape(shape))  # a run of non-boundary cells shares one verdict
    run_inside = shapely.contains_xy(polygon, origin[0] + (lo[0] + c0 + 0.5) * cell, origin[1] + (lo[1] + rows + 0.5) * cell)
    rows, c0, length = rows[run_inside], c0[run_inside], (c1 - c0 + 1)[run_inside]
    inside = np.repeat(rows * w + c0 - np.cumsum(length) + length, length) + np.arange(length.sum())

    pairs = np.unique(marked * max(len(segments), 1) + seg)  # distinct (cell, segment), cell-major
    cells, segs = pairs // max(len(segments), 1), pairs % max(len(segments), 1)
    first = np.r_[True, cells[1:] != cells[:-1]]
    count = np.diff(np.r_[np.flatnonzero(first), len(cells)])
    boundary, line_seg = cells[first], np.where(count == 1, segs[first], -1)
    if not valid:
        line_seg[:] = -1
    # a single edge either crosses the whole (padded) cell — a line cell — or misses it: uniform cell
    single = np.flatnonzero(line_seg >= 0)
    iy, ix = np.divmod(boundary[single], w)
    pad = 2 * MARGIN
    x0 = origin[0] + (lo[0] + ix) * cell - pad
    y0 = origin[1] + (lo[1] + iy) * cell - pad
    enter, exit_ = _chord_params(segments[line_seg[single]], x0, y0, x0 + cell + 2 * pad, y0 + cell + 2 * pad)
    misses = (enter > exit_) | (exit_ < -_PARAM_EPS) | (enter > 1 + _PARAM_EPS)
    crosses = ~misses & (enter > _PARAM_EPS) & (exit_ < 1 - _PARAM_EPS)
    line_seg[single[~crosses]] = -1
    uniform = single[misses]
    if len(uniform):  # boundary-free after all: one centre test decides the cell
        uy, ux = np.divmod(boundary[uniform], w)
        centre_in = shapely.contains_xy(polygon, origin[0] + (lo[0] + ux + 0.5) * cell, origin[1] + (lo[1] + uy + 0.5) * cell)
        inside = np.concatenate([inside, boundary[uniform[centre_in]]])
        keep = np.ones(len(boundary), dtype=bool)
        keep[uniform] = False
        boundary, line_seg = boundary[keep], line_seg[keep]
    return inside, boundary, line_seg


def index_polygons(polygons: np.ndarray, center_xy, half_extent: float = 128.0, cell: float = 0.25) -> PointIndex:
    """Classify a grid of ``cell`` m over the polygons within ±half_extent of ``center_xy``.

    Points off the grid fall back to shapely (exact, slower). 16 bytes per cell per 64 polygons.
    """
    polygons = shapely.from_wkb(shapely.to_wkb(polygons)) if len(polygons) else np.zeros(0, dtype=object)
    shapely.prepare(polygons)
    P = len(polygons)
    W = max(1, -(-P // 64))
    bounds = shapely.bounds(polygons).reshape(P, 4)
    center = np.asarray(center_xy, dtype=np.float64)
    lower, upper = center - half_extent, center + half_extent
    if P:  # no need to classify beyond the polygons: cells there are outside all of them
        lower = np.maximum(lower, bounds[:, :2].min(axis=0) - 2 * cell)
        upper = np.maximum(np.minimum(upper, bounds[:, 2:].max(axis=0) + 2 * cell), lower)
    origin = np.floor(lower) - _ORIGIN_JITTER * cell
    nx, ny = (np.ceil((upper - origin) / cell).astype(np.int64) + 1).tolist()
    table = np.zeros((ny * nx, 2 * W), dtype=np.uint64)
    seg_parts, left_parts, e_cell, e_poly, e_seg = [], [], [], [], []
    n_seg = 0
    for p in range(P):
        segments, left = _ring_segments(polygons[p])
        seg_parts.append(segments)
        left_parts.append(left)
        lo = np.floor((bounds[p, :2] - MARGIN - origin) / cell).astype(np.int64)
        hi = np.floor((bounds[p, 2:] + MARGIN - origin) / cell).astype(np.int64)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [nx - 1, ny - 1])
        if (hi < lo).any() or not len(segments):
            n_seg += len(segments)
            continue
        shape = (int(hi[1] - lo[1] + 1), int(hi[0] - lo[0] + 1))
        inside, boundary, line_seg = _classify_polygon(polygons[p], segments, origin, cell, lo, shape,
                                                       bool(shapely.is_valid(polygons[p])))
        to_global = lambda local: (local // shape[1] + lo[1]) * nx + local % shape[1] + lo[0]  # noqa: E731
        bit = np.uint64(1) << np.uint64(p % 64)
        table[to_global(inside), p // 64] |= bit
        table[to_global(boundary), W + p // 64] |= bit
        e_cell.append(to_global(boundary))
        e_poly.append(np.full(len(boundary), p, dtype=np.int64))
        e_seg.append(np.where(line_seg >= 0, line_seg + n_seg, -1))  # rows of the concatenated segments
        n_seg += len(segments)
    e_cell, e_poly, e_seg = (np.concatenate(v) if v else np.zeros(0, np.int64) for v in (e_cell, e_poly, e_seg))
    order = np.argsort(e_cell, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(e_cell, minlength=ny * nx))])
    segments = np.concatenate(seg_parts) if seg_parts else np.zeros((0, 4))
    interior_left = np.concatenate(left_parts) if left_parts else np.zeros(0, dtype=bool)
    return PointIndex(polygons, bounds, origin, float(cell), (ny, nx), table, start, e_poly[order],
                      _entry_lines(segments, interior_left, e_seg[order]))


def _entry_lines(segments: np.ndarray, interior_left: np.ndarray, entry_segment: np.ndarray) -> np.ndarray:
    """(E, 4) x, y, nx, ny per entry: signed distance (p − a)·n > 0 inside; NaN rows for shapely entries."""
    out = np.full((len(entry_segment), 4), np.nan)
    line = entry_segment >= 0
    seg = segments[entry_segment[line]]
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    sign = np.where(interior_left[entry_segment[line]], 1.0, -1.0) / np.hypot(ex, ey)
    out[line] = np.column_stack([seg[:, 0], seg[:, 1], -ey * sign, ex * sign])  # left normal, flipped if needed
    return out


def _shapely_resolve(index: PointIndex, xy: np.ndarray, bits: np.ndarray, m: np.ndarray, p: np.ndarray) -> None:
    """Set bits[m, p] where polygon p contains point m, asking shapely, grouped by polygon."""
    order = np.argsort(p, kind="stable")
    m, p = m[order], p[order]
    splits = np.flatnonzero(np.diff(p)) + 1
    for m_group, p_group in zip(np.split(m, splits), np.split(p, splits)):
        if len(m_group):
            q = int(p_group[0])
            hit = shapely.contains_xy(index.polygons[q], xy[m_group, 0], xy[m_group, 1])
            bits[m_group[hit], q // 64] |= np.uint64(1) << np.uint64(q % 64)


def contained_bits(index: PointIndex, points, mask: np.ndarray | None = None) -> np.ndarray:
    """Bitmask of the polygons strictly containing each point; only ``mask`` (W,) polygons if given.  (..., 2) → (..., W)"""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-1] != 2:
        raise ShapeError(f"contained_bits: points must be (..., 2), got {points.shape}")
    xy = points.reshape(-1, 2)  # (M, 2)
    W = index.num_words
    ny, nx = index.shape
    inv = 1.0 / index.cell
    rx = (xy[:, 0] - index.origin[0]) * inv  # (M,) in cells
    ry = (xy[:, 1] - index.origin[1]) * inv
    with np.errstate(invalid="ignore"):
        on_grid = (rx >= 0) & (rx < nx) & (ry >= 0) & (ry < ny)  # NaN → off
        cell_id = ry.astype(np.int64) * nx + rx.astype(np.int64)  # truncation = floor where on the grid
    cell_id[~on_grid] = 0
    table = np.take(index.table, cell_id, axis=0)  # (M, 2W)
    bits, unsure = table[:, :W], table[:, W:]
    if mask is not None:
        bits &= mask
        unsure &= mask
    rows = np.flatnonzero(on_grid & (unsure[:, 0] != 0 if W == 1 else unsure.any(axis=1)))
    if len(rows):  # boundary cells: expand their entries (grouped by point), side test on line cells
        first = index.entry_start[cell_id[rows]]
        count = index.entry_start[cell_id[rows] + 1] - first
        offsets = np.cumsum(count) - count
        e = np.repeat(first - offsets, count) + np.arange(offsets[-1] + count[-1])
        m = np.repeat(rows, count)
        line = index.entry_line[e]  # (K, 4)
        with np.errstate(invalid="ignore"):
            dist = (xy[m, 0] - line[:, 0]) * line[:, 2] + (xy[m, 1] - line[:, 1]) * line[:, 3]
            hit = dist > _SIDE_TOLERANCE
            ask = ~(hit | (dist < -_SIDE_TOLERANCE))  # near the edge, or not a line cell (NaN)
        p = index.entry_polygon[e]
        if mask is not None:
            wanted = ((mask[p // 64] >> (p % 64).astype(np.uint64)) & np.uint64(1)) != 0
            hit &= wanted
            ask &= wanted
        one = np.uint64(1) << (p % 64).astype(np.uint64)
        for w in range(W):  # OR the entries of each point: they are consecutive
            in_word = hit if W == 1 else hit & (p // 64 == w)
            bits[rows, w] |= np.bitwise_or.reduceat(np.where(in_word, one, np.uint64(0)), offsets)
        _shapely_resolve(index, xy, bits, m[ask], p[ask])
    off = np.flatnonzero(~on_grid)
    if len(off):  # beyond the grid: every polygon whose bounding box holds the point is asked
        bits[off] = 0
        b = index.bounds
        with np.errstate(invalid="ignore"):
            hit = ((xy[off, None, 0] >= b[:, 0]) & (xy[off, None, 0] <= b[:, 2])
                   & (xy[off, None, 1] >= b[:, 1]) & (xy[off, None, 1] <= b[:, 3]))  # (O, P)
        if mask is not None:
            hit &= np.unpackbits(mask.view(np.uint8), bitorder="little")[: len(index.polygons)].astype(bool)
        o, q = np.nonzero(hit)
        _shapely_resolve(index, xy, bits, off[o], q)
    return bits.reshape(points.shape[:-1] + (W,))
