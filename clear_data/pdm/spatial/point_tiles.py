"""Exact tile classification behind ``point_index``: which polygons hold each cell of a tile, and how sure.

The grid has square cells of ``cell`` m in tiles of ``TILE_ROWS`` × ``TILE_COLS`` cells. A tile
is classified the first time a query needs it; for each polygon a cell is

* *inside*: the closed cell lies in the polygon's interior;
* *outside*: it lies in the exterior (stored as nothing);
* *boundary*: an edge passes within ``MARGIN`` of the cell. Boundary cells crossed by exactly
  one edge that runs through the whole cell are *line* cells: there the answer is the side of
  that edge, decided in float when the point is farther than 1 nm from it. Everything else
  (vertices, several edges, invalid polygons) goes to shapely at query time.

Boundary cells come from rasterising the edges near the tile; runs of non-boundary cells along a
row share one verdict, asked of shapely at one cell centre (one question per tile and polygon
when no edge comes near the tile). Classification is exact, so answers never depend on which
tiles were classified before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

MARGIN = 1e-6  # m; ≫ rounding of UTM coordinates (~5e-10 m), ≪ any real distance
STRIP_BITS = 6
TILE_COLS = 1 << STRIP_BITS  # a tile row (a "strip") is 64 cells: a cell's strip is its row-major id >> 6
TILE_ROWS = 4
TILE_CELLS = TILE_ROWS * TILE_COLS
SIDE_TOLERANCE = 1e-9  # m: closer to a line cell's edge than this, shapely decides
_ORIGIN_JITTER = 0.3713  # in cells: keeps grid lines off the round coordinates map edges often sit on
_PARAM_EPS = 1e-9


@dataclass(frozen=True)
class TileGrid:
    """The polygons, their edges and the grid geometry; immutable once built (``build_grid``)."""

    polygons: np.ndarray  # (P,) prepared
    bounds: np.ndarray  # (P, 4) minx, miny, maxx, maxy
    valid: np.ndarray  # (P,) bool: GEOS-valid (line cells trust edge orientation only then)
    origin: np.ndarray  # (2,) lower-left corner of cell (0, 0); row and column 0 count as off the grid
    cell: float  # m
    shape: tuple[int, int]  # (ny, nx) cells; ny a multiple of TILE_ROWS, nx of TILE_COLS
    segments: np.ndarray  # (4, S) ring edges: rows ax, ay, bx, by; grouped by polygon in order
    segment_polygon: np.ndarray  # (S,) int64
    interior_left: np.ndarray  # (S,) bool: the polygon's interior is on the edge's left
    polygon_tiles: np.ndarray  # (4, P) tile range tx0, ty0, tx1, ty1 of each padded bounding box
    tile_start: np.ndarray  # (tiles + 1,) edges near tile t: tile_segments[tile_start[t]:tile_start[t + 1]]
    tile_segments: np.ndarray  # (Q,) int64

    @property
    def num_words(self) -> int:
        return max(1, -(-len(self.polygons) // 64))

    @property
    def tiles_x(self) -> int:
        return self.shape[1] // TILE_COLS

    @property
    def num_strips(self) -> int:
        return self.shape[0] * self.tiles_x


class TileMemo:
    """Classified tiles, one strip (tile row) after another in classification order; grows with queries.

    The cell with row-major id c is memo row slot[c >> STRIP_BITS]·TILE_COLS + (c & (TILE_COLS − 1)).
    Strip slot 0 is all-zero: off-grid points read it through the extra strip id ``num_strips``.
    """

    __slots__ = ("slot", "inside", "boundary", "entry_start", "entry_stop", "entry_polygon", "entry_line")

    def __init__(self, grid: TileGrid):
        W = grid.num_words
        self.slot = np.full(grid.num_strips + 1, -1, dtype=np.int32)  # -1: not classified yet
        self.slot[grid.num_strips] = 0
        self.inside = np.zeros((TILE_COLS, W), dtype=np.uint64)  # (R, W) polygons holding the closed cell
        self.boundary = np.zeros((TILE_COLS, W), dtype=np.uint64)  # (R, W) polygons with an edge near the cell
        self.entry_start = np.zeros(TILE_COLS, dtype=np.int64)  # boundary entries of row r: [start[r], stop[r])
        self.entry_stop = np.zeros(TILE_COLS, dtype=np.int64)
        self.entry_polygon = np.zeros(0, dtype=np.int64)  # (E,)
        self.entry_line = np.zeros((0, 4))  # (E, 4) line cells: a point (x, y) of the edge and the unit
        #                                     normal into the polygon (nx, ny); NaN where shapely decides

    @property
    def num_tiles(self) -> int:
        return (len(self.inside) // TILE_COLS - 1) // TILE_ROWS


def _ring_segments(polygons: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(4, S) edges ax, ay, bx, by of every ring (shells and holes), their polygon, interior on their left."""
    parts, part_polygon = shapely.get_parts(polygons, return_index=True)
    rings, ring_part = shapely.get_rings(parts, return_index=True)
    if not len(rings):
        return np.zeros((4, 0)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    shell = np.r_[True, ring_part[1:] != ring_part[:-1]]  # a part's first ring
    left = shapely.is_ccw(rings) == shell  # CCW shell, CW hole: interior on the left
    xy, ring = shapely.get_coordinates(rings, return_index=True)
    x, y = xy[:, 0], xy[:, 1]
    same = ring[1:] == ring[:-1]
    seg_ring = ring[:-1][same]
    return (np.stack([x[:-1][same], y[:-1][same], x[1:][same], y[1:][same]]),
            part_polygon[ring_part[seg_ring]].astype(np.int64), left[seg_ring])


def _tile_ranges(x0, y0, x1, y1, origin: np.ndarray, size: tuple[float, float], ntx: int, nty: int) -> np.ndarray:
    """(4, K) tile index ranges tx0, ty0, tx1, ty1 of boxes (K,) each, clipped to the grid (empty: tx1 < tx0)."""
    out = np.empty((4, len(x0)), dtype=np.int64)
    for row, v, o, s, lo, hi in ((0, x0, origin[0], size[0], 0, ntx), (1, y0, origin[1], size[1], 0, nty),
                                 (2, x1, origin[0], size[0], -1, ntx - 1), (3, y1, origin[1], size[1], -1, nty - 1)):
        out[row] = np.minimum(np.maximum(np.floor((v - o) / s), lo), hi)
    return out


def _expand_ranges(ranges: np.ndarray, num_tiles_x: int) -> tuple[np.ndarray, np.ndarray]:
    """Every tile of each (4, K) range: (column of the range, tile id), row-major within a range."""
    width = np.maximum(ranges[2] - ranges[0] + 1, 0)
    count = width * np.maximum(ranges[3] - ranges[1] + 1, 0)
    k = np.repeat(np.arange(ranges.shape[1]), count)
    j = np.arange(len(k)) - np.repeat(np.cumsum(count) - count, count)
    dy, dx = np.divmod(j, np.maximum(width[k], 1))
    return k, (ranges[1, k] + dy) * num_tiles_x + ranges[0, k] + dx


def build_grid(polygons: np.ndarray, center_xy, half_extent: float, cell: float) -> TileGrid:
    """The grid over the polygons within ±half_extent of ``center_xy``; prepares the polygons in place."""
    polygons = np.asarray(polygons, dtype=object).reshape(-1)
    shapely.prepare(polygons)
    P = len(polygons)
    bounds = shapely.bounds(polygons).reshape(P, 4)
    center = np.asarray(center_xy, dtype=np.float64)
    lower, upper = center - half_extent, center + half_extent
    if P:  # no need to cover more than the polygons: cells beyond are outside all of them
        with np.errstate(invalid="ignore"):
            lower = np.maximum(lower, np.nanmin(bounds[:, :2], axis=0) - 2 * cell)
            upper = np.maximum(np.minimum(upper, np.nanmax(bounds[:, 2:], axis=0) + 2 * cell), lower)
        lower, upper = np.nan_to_num(lower, nan=center - half_extent), np.nan_to_num(upper, nan=center + half_extent)
    origin = np.floor(lower) - (1 + _ORIGIN_JITTER) * cell  # row and column 0 count as off the grid
    nx, ny = (np.ceil((upper - origin) / cell).astype(np.int64) + 1).tolist()
    ntx, nty = -(-nx // TILE_COLS), -(-ny // TILE_ROWS)
    size, pad = (TILE_COLS * cell, TILE_ROWS * cell), 2 * cell  # generous pads: rounding never hides a pair
    segments, segment_polygon, interior_left = _ring_segments(polygons)
    b = bounds.T
    with np.errstate(invalid="ignore"):
        polygon_tiles = _tile_ranges(b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad, origin, size, ntx, nty)
    polygon_tiles[:, ~np.isfinite(bounds).all(axis=1)] = np.array([[1], [1], [0], [0]])  # empty polygons: no tiles
    ax, ay, bx, by = segments
    seg, tile = _expand_ranges(_tile_ranges(np.minimum(ax, bx) - pad, np.minimum(ay, by) - pad, np.maximum(ax, bx) + pad,
                                            np.maximum(ay, by) + pad, origin, size, ntx, nty), ntx)
    order = np.argsort(tile, kind="stable")
    tile_start = np.concatenate([[0], np.cumsum(np.bincount(tile, minlength=ntx * nty))])
    return TileGrid(polygons, bounds, shapely.is_valid(polygons).astype(bool).reshape(P), origin, float(cell),
                    (nty * TILE_ROWS, ntx * TILE_COLS), segments, segment_polygon, interior_left, polygon_tiles,
                    tile_start, seg[order])


def _chord_params(ax, ay, bx, by, x0, y0, x1, y1) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [enter, exit] of the segments' lines a → b inside boxes (empty: enter > exit); (K,) each."""
    enter = np.full(len(ax), -np.inf)
    exit_ = np.full(len(ax), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a, d, lo, hi in ((ax, bx - ax, x0, x1), (ay, by - ay, y0, y1)):
            t_lo, t_hi = (lo - a) / d, (hi - a) / d
            moving = d != 0
            held = (a >= lo) & (a <= hi)
            enter = np.where(moving, np.maximum(enter, np.minimum(t_lo, t_hi)), np.where(held, enter, np.inf))
            exit_ = np.where(moving, np.minimum(exit_, np.maximum(t_lo, t_hi)), np.where(held, exit_, -np.inf))
    return enter, exit_


def _boundary_marks(grid: TileGrid, tiles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct (cell, edge) pairs, cell-major, for every cell of ``tiles`` within MARGIN of an edge.

    Cells are numbered k·TILE_CELLS + row·TILE_COLS + column for the k-th tile of ``tiles``. Each
    edge is clipped to the tile (padded by a cell) and cut into pieces shorter than a cell, so each
    piece's margin-padded bounding box spans at most 2 × 2 cells; marking those boxes covers the
    boundary. Marks in other tiles are dropped (their tile marks them itself).
    """
    start, stop = grid.tile_start[tiles], grid.tile_start[tiles + 1]
    count = stop - start
    k = np.repeat(np.arange(len(tiles)), count)  # (Q,) row of ``tiles``
    seg = grid.tile_segments[np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())]
    cell = grid.cell
    ty, tx = np.divmod(tiles[k], grid.tiles_x)
    x0, y0 = grid.origin[0] + tx * (TILE_COLS * cell) - cell, grid.origin[1] + ty * (TILE_ROWS * cell) - cell
    ax, ay, bx, by = grid.segments[:, seg]
    enter, exit_ = _chord_params(ax, ay, bx, by, x0, y0, x0 + (TILE_COLS + 2) * cell, y0 + (TILE_ROWS + 2) * cell)
    t0, t1 = np.maximum(enter, 0.0), np.minimum(exit_, 1.0)
    keep = np.flatnonzero(t0 <= t1)
    k, seg, t0, t1, tx, ty, ax, ay = k[keep], seg[keep], t0[keep], t1[keep], tx[keep], ty[keep], ax[keep], ay[keep]
    dx, dy = bx[keep] - ax, by[keep] - ay
    pieces = np.maximum(np.ceil(np.hypot(dx, dy) * (t1 - t0) / (0.99 * cell)), 1).astype(np.int64)
    q = np.repeat(np.arange(len(seg)), pieces)  # (R,) clipped edge of each piece
    j = np.arange(len(q)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    span = ((t1 - t0) / pieces)[q]
    ta, tb = t0[q] + span * j, t0[q] + span * (j + 1)
    ends = []
    for a, d, o, first in ((ax[q], dx[q], grid.origin[0], tx[q] * TILE_COLS), (ay[q], dy[q], grid.origin[1], ty[q] * TILE_ROWS)):
        pa, pb = a + d * ta, a + d * tb  # piece end points, then the cells (in the tile) of their padded box
        ends.append((np.floor((np.minimum(pa, pb) - MARGIN - o) / cell).astype(np.int64) - first,
                     np.floor((np.maximum(pa, pb) + MARGIN - o) / cell).astype(np.int64) - first))
    base, sq, S = k[q] * TILE_CELLS, seg[q], max(grid.segments.shape[1], 1)
    keys = []
    for ly in ends[1]:
        for lx in ends[0]:
            mine = (ly >= 0) & (ly < TILE_ROWS) & (lx >= 0) & (lx < TILE_COLS)
            keys.append((base + ly * TILE_COLS + lx)[mine] * S + sq[mine])
    keys = np.sort(np.concatenate(keys))  # np.unique hashes: several times slower here
    keys = keys[np.r_[True, keys[1:] != keys[:-1]]] if len(keys) else keys
    return keys // S, keys % S


def _free_runs(edge: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of non-boundary cells along each row: (row, first column, last column), each (R,)."""
    h, w = edge.shape
    er, ec = np.unravel_index(np.flatnonzero(edge), edge.shape)  # row-major, as np.nonzero (2x faster)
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


def contains_grouped(polygons: np.ndarray, p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """shapely ``contains_xy(polygons[p], x, y)`` for many (p, x, y), one call per distinct polygon.  → (K,) bool"""
    out = np.zeros(len(p), dtype=bool)
    order = np.argsort(p, kind="stable")
    splits = np.flatnonzero(np.diff(p[order])) + 1
    for rows in np.split(order, splits):
        if len(rows):
            out[rows] = shapely.contains_xy(polygons[p[rows[0]]], x[rows], y[rows])
    return out


def _or_bits(table: np.ndarray, cells: np.ndarray, polygons: np.ndarray) -> None:
    """table[cell, p // 64] |= bit p % 64 for every (cell, p); ``table`` (R, W) is C-contiguous."""
    np.bitwise_or.at(table.reshape(-1), cells * table.shape[1] + polygons // 64, np.uint64(1) << (polygons % 64).astype(np.uint64))


def _entry_lines(grid: TileGrid, entry_segment: np.ndarray) -> np.ndarray:
    """(E, 4) x, y, nx, ny per entry: signed distance (p − a)·n > 0 inside; NaN rows for shapely entries."""
    out = np.full((len(entry_segment), 4), np.nan)
    line = entry_segment >= 0
    ax, ay, bx, by = grid.segments[:, entry_segment[line]]
    ex, ey = bx - ax, by - ay
    sign = np.where(grid.interior_left[entry_segment[line]], 1.0, -1.0) / np.hypot(ex, ey)
    out[line] = np.stack([ax, ay, -ey * sign, ex * sign], axis=1)  # left normal, flipped if needed
    return out


def classify_tiles(grid: TileGrid, memo: TileMemo, tiles: np.ndarray) -> None:
    """Classify every cell of ``tiles`` (sorted, not yet classified) for every polygon; append them to ``memo``."""
    cell, W, K = grid.cell, grid.num_words, len(tiles)
    ty, tx = np.divmod(tiles, grid.tiles_x)
    pt = grid.polygon_tiles
    near = ((tx[:, None] >= pt[0]) & (tx[:, None] <= pt[2])
            & (ty[:, None] >= pt[1]) & (ty[:, None] <= pt[3]))  # (K, P) bounding boxes meet
    pair_k, pair_p = np.unravel_index(np.flatnonzero(near), near.shape)  # (G,) sorted by tile, then polygon
    P = max(len(grid.polygons), 1)
    pair_key = pair_k * P + pair_p

    cells, segs = _boundary_marks(grid, tiles)  # distinct, cell-major; edges grouped by polygon
    poly = grid.segment_polygon[segs]
    first = np.r_[True, (cells[1:] != cells[:-1]) | (poly[1:] != poly[:-1])] if len(cells) else np.zeros(0, bool)
    count = np.diff(np.r_[np.flatnonzero(first), len(cells)])
    b_cell, b_poly = cells[first], poly[first]  # (B,) boundary (cell, polygon)
    line_seg = np.where((count == 1) & grid.valid[b_poly], segs[first], -1)
    b_k, local = np.divmod(b_cell, TILE_CELLS)
    ly, lx = np.divmod(local, TILE_COLS)
    iy, ix = ty[b_k] * TILE_ROWS + ly, tx[b_k] * TILE_COLS + lx  # grid cell
    b_key = b_k * P + b_poly
    b_pair = np.searchsorted(pair_key, b_key)
    if len(b_key) and not np.array_equal(pair_key[np.minimum(b_pair, len(pair_key) - 1)] if len(pair_key) else b_pair, b_key):
        pair_key = np.union1d(pair_key, b_key)  # a boundary the padded boxes missed (float rounding): add its pair
        pair_k, pair_p = np.divmod(pair_key, P)
        b_pair = np.searchsorted(pair_key, b_key)

    # runs of non-boundary cells share a verdict; a (tile, polygon) without boundary cells is one run
    edge = np.zeros((len(pair_k), TILE_ROWS, TILE_COLS), dtype=bool)
    edge[b_pair, ly, lx] = True
    crossed = np.zeros(len(pair_k), dtype=bool)
    crossed[b_pair] = True
    plain = np.flatnonzero(~crossed)
    rows, c0, c1 = _free_runs(edge[crossed].reshape(-1, TILE_COLS))
    run_pair = np.flatnonzero(crossed)[rows // TILE_ROWS]
    run_k, run_ly = pair_k[run_pair], rows % TILE_ROWS

    # a single edge either crosses the whole (padded) cell — a line cell — or misses it: a uniform cell
    single = np.flatnonzero(line_seg >= 0)
    pad = 2 * MARGIN
    x0, y0 = grid.origin[0] + ix[single] * cell - pad, grid.origin[1] + iy[single] * cell - pad
    enter, exit_ = _chord_params(*grid.segments[:, line_seg[single]], x0, y0, x0 + cell + 2 * pad, y0 + cell + 2 * pad)
    misses = (enter > exit_) | (exit_ < -_PARAM_EPS) | (enter > 1 + _PARAM_EPS)
    crosses = ~misses & (enter > _PARAM_EPS) & (exit_ < 1 - _PARAM_EPS)
    line_seg[single[~crosses]] = -1
    uniform = single[misses]

    # one shapely batch per polygon: cell centres of plain tiles, runs and uniform cells
    qy = np.concatenate([ty[pair_k[plain]] * TILE_ROWS, ty[run_k] * TILE_ROWS + run_ly, iy[uniform]])
    qx = np.concatenate([tx[pair_k[plain]] * TILE_COLS, tx[run_k] * TILE_COLS + c0, ix[uniform]])
    qp = np.concatenate([pair_p[plain], pair_p[run_pair], b_poly[uniform]])
    verdict = contains_grouped(grid.polygons, qp, grid.origin[0] + (qx + 0.5) * cell, grid.origin[1] + (qy + 0.5) * cell)
    v_plain, v_run, v_uniform = np.split(verdict, [len(plain), len(plain) + len(run_pair)])

    inside = np.zeros((K * TILE_CELLS, W), dtype=np.uint64)  # this batch's rows
    inside_pairs = plain[v_plain]
    if len(inside_pairs):  # whole tiles: OR their polygons' bits per tile, then write all their cells
        tile_bits = np.zeros((K, W), dtype=np.uint64)
        _or_bits(tile_bits, pair_k[inside_pairs], pair_p[inside_pairs])
        inside.reshape(K, TILE_CELLS, W)[:] = tile_bits[:, None, :]
    length = (c1 - c0 + 1)[v_run]
    run_start = (run_k * TILE_CELLS + run_ly * TILE_COLS + c0)[v_run]
    run_cells = np.repeat(run_start - np.cumsum(length) + length, length) + np.arange(length.sum())
    _or_bits(inside, np.concatenate([run_cells, b_cell[uniform[v_uniform]]]),
             np.concatenate([np.repeat(pair_p[run_pair[v_run]], length), b_poly[uniform[v_uniform]]]))
    keep = np.ones(len(b_cell), dtype=bool)
    keep[uniform] = False
    b_cell, b_poly, line_seg = b_cell[keep], b_poly[keep], line_seg[keep]
    boundary = np.zeros((K * TILE_CELLS, W), dtype=np.uint64)
    _or_bits(boundary, b_cell, b_poly)

    # boundary entries, grouped by cell, appended to the memo; tile k's strips get consecutive slots
    offset = len(memo.entry_polygon)
    starts = np.flatnonzero(np.r_[True, b_cell[1:] != b_cell[:-1]]) if len(b_cell) else np.zeros(0, np.int64)
    entry_start, entry_stop = np.zeros(K * TILE_CELLS, dtype=np.int64), np.zeros(K * TILE_CELLS, dtype=np.int64)
    entry_start[b_cell[starts]] = offset + starts
    entry_stop[b_cell[starts]] = offset + np.r_[starts[1:], len(b_cell)]
    strips = (ty[:, None] * TILE_ROWS + np.arange(TILE_ROWS)) * grid.tiles_x + tx[:, None]  # (K, TILE_ROWS)
    memo.slot[strips.reshape(-1)] = len(memo.inside) // TILE_COLS + np.arange(K * TILE_ROWS)
    memo.inside = np.concatenate([memo.inside, inside])
    memo.boundary = np.concatenate([memo.boundary, boundary])
    memo.entry_start = np.concatenate([memo.entry_start, entry_start])
    memo.entry_stop = np.concatenate([memo.entry_stop, entry_stop])
    memo.entry_polygon = np.concatenate([memo.entry_polygon, b_poly])
    memo.entry_line = np.concatenate([memo.entry_line, _entry_lines(grid, line_seg)])
