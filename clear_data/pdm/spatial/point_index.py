"""Exact, fast "which polygons strictly contain this point" for hundreds of thousands of points.

A pool asks about ~400k footprint points per scene, and the answer must be shapely's
``contains_xy`` (strict interior) bit for bit. The index is a 0.25 m grid over the scene whose
tiles are classified lazily (``point_tiles``), the first time a queried point falls in one: a
pool touches ~1% of the ±128 m grid and PDM-Closed far less, so building an index costs a few
milliseconds and each scene pays only for the cells it asks about, once.

A lookup is one gather per point; points in boundary cells take a float side test on *line*
cells and shapely settles the rest, so every answer is the exact GEOS answer. Membership comes
back as a bitmask per point, ``(M, W)`` uint64 with bit p % 64 of word p // 64 for polygon p.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clear_data.errors import ShapeError
from clear_data.pdm.spatial.point_tiles import (
    SIDE_TOLERANCE,
    STRIP_BITS,
    TILE_COLS,
    TILE_ROWS,
    TileGrid,
    TileMemo,
    build_grid,
    classify_tiles,
    contains_grouped,
)

CHUNK = 1 << 15  # points per pass: the temporaries stay in cache (2-3x faster than one pass over a pool)
GUESS_STRIDE = 8  # every 8th point picks the tiles to classify up front; the rest are classified late


@dataclass(frozen=True)
class PointIndex:
    """A lazily classified grid over polygons; build with ``index_polygons``.

    ``memo`` grows as queries classify tiles; answers never depend on what it holds.
    """

    grid: TileGrid
    memo: TileMemo = field(compare=False, repr=False)

    @property
    def polygons(self) -> np.ndarray:
        return self.grid.polygons

    @property
    def num_words(self) -> int:
        return self.grid.num_words

    @property
    def classified_tiles(self) -> int:
        return self.memo.num_tiles


def polygon_bits(selected: np.ndarray, num_words: int) -> np.ndarray:
    """Pack (..., P) bool selections into (..., W) uint64 words (bit p % 64 of word p // 64)."""
    selected = np.asarray(selected, dtype=bool)
    bits = np.zeros(selected.shape[:-1] + (num_words * 64,), dtype=np.uint8)
    bits[..., : selected.shape[-1]] = selected
    return np.packbits(bits, axis=-1, bitorder="little").view(np.uint64)


def index_polygons(polygons: np.ndarray, center_xy, half_extent: float = 128.0, cell: float = 0.25) -> PointIndex:
    """A grid of ``cell`` m over the polygons within ±half_extent of ``center_xy``; tiles are classified on demand.

    Points off the grid fall back to shapely (exact, slower). The polygons are prepared in place.
    """
    grid = build_grid(polygons, center_xy, half_extent, cell)
    return PointIndex(grid, TileMemo(grid))


def _cell_codes(grid: TileGrid, xy: np.ndarray) -> np.ndarray:
    """Row-major cell id of each point; ``num_strips · TILE_COLS`` off the grid.  (C, 2) → (C,) int32

    Row and column 0 count as off the grid, so truncation toward zero can stand in for floor and
    the bounds test is one unsigned compare per axis (NaN and huge values land off too).
    """
    ny, nx = grid.shape
    rx = np.subtract(xy[:, 0], grid.origin[0])
    rx *= 1.0 / grid.cell
    ry = np.subtract(xy[:, 1], grid.origin[1])
    ry *= 1.0 / grid.cell
    with np.errstate(invalid="ignore"):
        ix = rx.astype(np.int32)
        iy = ry.astype(np.int32)
    on_grid = ((ix - np.int32(1)).view(np.uint32) < np.uint32(nx - 1)) & ((iy - np.int32(1)).view(np.uint32) < np.uint32(ny - 1))
    off = np.int32(grid.num_strips * TILE_COLS)
    return (iy * np.int32(nx) + ix - off) * on_grid + off


def _classify_new(index: PointIndex, codes: np.ndarray) -> None:
    """Classify the tiles of these cells that are not classified yet, in one batch."""
    slot = index.memo.slot
    strip = codes >> STRIP_BITS
    strip = strip[slot[strip] < 0]
    if len(strip):
        iy, tx = np.divmod(strip, index.grid.tiles_x)
        wanted = np.zeros(len(slot), dtype=bool)
        wanted[(iy // TILE_ROWS) * index.grid.tiles_x + tx] = True
        classify_tiles(index.grid, index.memo, np.flatnonzero(wanted))


def _lookup(index: PointIndex, xy: np.ndarray, mask: np.ndarray | None):
    """One gather per point.  xy (C, 2) → bits (C, W); rows with boundary bits and their memo rows; rows off the
    grid; rows in tiles not classified yet (their bits are left 0) and their cell codes."""
    memo = index.memo
    code = _cell_codes(index.grid, xy)
    slot = memo.slot[code >> STRIP_BITS]
    late = np.flatnonzero(slot < 0)
    slot[late] = 0
    cell = (slot << STRIP_BITS) | (code & np.int32(TILE_COLS - 1))  # memo rows; off the grid: slot 0, all zero
    bits = np.take(memo.inside, cell, axis=0)  # (C, W)
    unsure = np.take(memo.boundary, cell, axis=0)
    if mask is not None:
        bits &= mask
        unsure &= mask
    rows = np.flatnonzero(unsure[:, 0] if unsure.shape[1] == 1 else unsure.any(axis=1))
    off = np.flatnonzero(cell < TILE_COLS)
    if len(late):
        off = off[code[off] == index.grid.num_strips * TILE_COLS]
    return bits, rows, cell[rows], off, late, code[late]


def _shapely_resolve(index: PointIndex, xy: np.ndarray, bits: np.ndarray, m: np.ndarray, p: np.ndarray) -> None:
    """Set bits[m, p] where polygon p contains point m, asking shapely, grouped by polygon."""
    hit = contains_grouped(index.polygons, p, xy[m, 0], xy[m, 1])
    m, p = m[hit], p[hit]
    np.bitwise_or.at(bits, (m, p // 64), np.uint64(1) << (p % 64).astype(np.uint64))


def _resolve_boundary(index: PointIndex, xy: np.ndarray, bits: np.ndarray, rows: np.ndarray, cells: np.ndarray,
                      mask: np.ndarray | None) -> None:
    """Points in boundary cells: their cell's entries (consecutive per point), side test on line cells, else shapely."""
    memo, W = index.memo, index.num_words
    first = memo.entry_start[cells]
    count = memo.entry_stop[cells] - first
    offsets = np.cumsum(count) - count
    e = np.repeat(first - offsets, count) + np.arange(offsets[-1] + count[-1])
    m = np.repeat(rows, count)
    line = memo.entry_line[e]  # (K, 4)
    with np.errstate(invalid="ignore"):
        dist = (xy[m, 0] - line[:, 0]) * line[:, 2] + (xy[m, 1] - line[:, 1]) * line[:, 3]
        hit = dist > SIDE_TOLERANCE
        ask = ~(hit | (dist < -SIDE_TOLERANCE))  # near the edge, or not a line cell (NaN)
    p = memo.entry_polygon[e]
    if mask is not None:
        wanted = ((mask[p // 64] >> (p % 64).astype(np.uint64)) & np.uint64(1)) != 0
        hit &= wanted
        ask &= wanted
    one = np.uint64(1) << (p % 64).astype(np.uint64)
    for w in range(W):  # OR the entries of each point: they are consecutive
        in_word = hit if W == 1 else hit & (p // 64 == w)
        bits[rows, w] |= np.bitwise_or.reduceat(np.where(in_word, one, np.uint64(0)), offsets)
    _shapely_resolve(index, xy, bits, m[ask], p[ask])


def contained_bits(index: PointIndex, points, mask: np.ndarray | None = None) -> np.ndarray:
    """Bitmask of the polygons strictly containing each point; only ``mask`` (W,) polygons if given.  (..., 2) → (..., W)"""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-1] != 2:
        raise ShapeError(f"contained_bits: points must be (..., 2), got {points.shape}")
    xy = points.reshape(-1, 2)  # (M, 2)
    M, W = len(xy), index.num_words
    _classify_new(index, _cell_codes(index.grid, xy[::GUESS_STRIDE]))
    bits = np.empty((M, W), dtype=np.uint64)
    parts = []
    for c in range(0, M, CHUNK):
        b, rows, cells, off, late, late_codes = _lookup(index, xy[c:c + CHUNK], mask)
        bits[c:c + CHUNK] = b
        parts.append((rows + c, cells, off + c, late + c, late_codes))
    late = np.concatenate([p[3] for p in parts]) if parts else np.zeros(0, np.int64)
    if len(late):  # tiles the guess missed: one more batch, then those points again
        _classify_new(index, np.concatenate([p[4] for p in parts]))
        b, rows, cells, off, _, _ = _lookup(index, xy[late], mask)
        bits[late] = b
        parts.append((late[rows], cells, late[off], late[:0], None))
    rows, cells, off = (np.concatenate([p[i] for p in parts]) if parts else np.zeros(0, np.int64) for i in range(3))
    if len(rows):
        _resolve_boundary(index, xy, bits, rows, cells, mask)
    if len(off):  # beyond the grid: every polygon whose bounding box holds the point is asked
        b = index.grid.bounds
        with np.errstate(invalid="ignore"):
            hit = ((xy[off, None, 0] >= b[:, 0]) & (xy[off, None, 0] <= b[:, 2])
                   & (xy[off, None, 1] >= b[:, 1]) & (xy[off, None, 1] <= b[:, 3]))  # (O, P)
        if mask is not None:
            hit &= np.unpackbits(mask.view(np.uint8), bitorder="little")[: len(index.polygons)].astype(bool)
        o, q = np.nonzero(hit)
        _shapely_resolve(index, xy, bits, off[o], q)
    return bits.reshape(points.shape[:-1] + (W,))
