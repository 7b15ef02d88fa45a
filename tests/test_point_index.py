"""The lazily classified point index answers exactly as shapely ``contains_xy``, whatever the query order.

Randomised polygons at UTM magnitudes (invalid, holed, multi-part, slivers, duplicate and
collinear vertices, edges on round coordinates, one covering the whole grid, one empty) and
points placed where a grid index can go wrong: vertices, edge points and their 1e-10 … 1e-6
neighbours, cell corners, the grid border, beyond it, NaN.
"""

from __future__ import annotations

import numpy as np
import shapely
import shapely.affinity

from clear_data.pdm.spatial.point_index import contained_bits, index_polygons, polygon_bits
from clear_data.pdm.spatial.point_tiles import TILE_COLS, TILE_ROWS

ORIGIN = np.array([587_310.0, 4_475_820.0])  # a UTM-sized offset: coordinates carry ~1e-10 m of rounding


def _polygons(rng) -> np.ndarray:
    shapes = []
    for _ in range(40):  # random convex and star-shaped polygons, some with many vertices
        c = rng.uniform(-90, 90, 2)
        k = int(rng.integers(3, 60))
        angle = np.sort(rng.uniform(0, 2 * np.pi, k))
        radius = rng.uniform(0.5, 25.0) * (rng.uniform(0.4, 1.0, k) if rng.random() < 0.5 else 1.0)
        shapes.append(shapely.Polygon(np.column_stack([c[0] + radius * np.cos(angle), c[1] + radius * np.sin(angle)])))
    shapes += [
        shapely.box(-10.0, -10.0, 10.0, 10.0),  # edges on round coordinates
        shapely.box(0.0, 0.0, 0.25, 0.25),  # one cell wide
        shapely.Polygon([(0, 0), (20, 0), (20, 20), (10, 20), (10, 20), (0, 20), (0, 10), (0, 0)]),  # duplicate, collinear
        shapely.Polygon([(-30, -30), (30, 30), (30, -30), (-30, 30)]),  # bowtie: invalid
        shapely.Point(40.0, -40.0).buffer(15.0).difference(shapely.Point(40.0, -40.0).buffer(6.0)),  # hole
        shapely.MultiPolygon([shapely.box(-80, 60, -70, 70), shapely.box(-60, 60, -50, 75)]),
        shapely.Polygon([(-50, -50), (50, -50 + 1e-7), (50, -50 + 2e-7)]),  # sliver thinner than the margin
        shapely.box(-500.0, -500.0, 500.0, 500.0),  # holds the whole grid: no edge near any tile
        shapely.Polygon(),
        shapely.affinity.rotate(shapely.box(-5, -60, 5, -20), 33.0),
    ]
    polygons = np.empty(len(shapes), dtype=object)
    polygons[:] = [shapely.affinity.translate(p, *ORIGIN) for p in shapes]
    return polygons


def _points(rng, polygons: np.ndarray) -> np.ndarray:
    vertices = shapely.get_coordinates(polygons)
    mids = 0.5 * (vertices[1:] + vertices[:-1])
    cells = ORIGIN + np.round(rng.uniform(-100, 100, (2000, 2)) / 0.25) * 0.25 + 0.3713 * 0.25  # grid-line ish
    near = [v + rng.normal(0, s, v.shape) for v in (vertices, mids) for s in (1e-10, 1e-9, 1e-7, 1e-6, 1e-3)]
    return np.concatenate([ORIGIN + rng.uniform(-160, 160, (30000, 2)), vertices, mids, cells, *near,
                           [[np.nan, ORIGIN[1]], [ORIGIN[0], np.inf]]])


def _official(polygons: np.ndarray, points: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.stack([shapely.contains_xy(p, points[:, 0], points[:, 1]) for p in polygons], axis=-1)  # (M, P)


def _unpack(bits: np.ndarray, num_polygons: int) -> np.ndarray:
    return np.unpackbits(np.ascontiguousarray(bits).view(np.uint8), axis=-1, bitorder="little")[..., :num_polygons].astype(bool)


def test_random_polygons_and_points_equal_shapely_in_any_query_order():
    rng = np.random.default_rng(20240611)
    polygons = _polygons(rng)
    points = _points(rng, polygons)
    official = _official(polygons, points)
    assert 0.02 < official.mean() < 0.9 and not official.all(axis=0).any()  # a test that can fail

    whole = index_polygons(polygons.copy(), ORIGIN, half_extent=128.0)
    assert whole.num_words == 1 and whole.classified_tiles == 0  # nothing is classified up front
    assert np.array_equal(_unpack(contained_bits(whole, points), len(polygons)), official)
    assert np.array_equal(_unpack(contained_bits(whole, points), len(polygons)), official)  # memoised
    # another index answers small shuffled batches: tiles classified piecemeal, same answers
    piecemeal = index_polygons(polygons.copy(), ORIGIN, half_extent=128.0)
    order = rng.permutation(len(points))
    for batch in np.array_split(order, 17):
        got = _unpack(contained_bits(piecemeal, points[batch].reshape(-1, 1, 2)), len(polygons))[:, 0]
        assert np.array_equal(got, official[batch])
    assert piecemeal.classified_tiles == whole.classified_tiles


def test_masked_queries_and_a_small_grid_equal_shapely():
    rng = np.random.default_rng(7)
    polygons = _polygons(rng)
    points = _points(rng, polygons)
    official = _official(polygons, points)
    index = index_polygons(polygons.copy(), ORIGIN + 30.0, half_extent=40.0)  # most points fall off the grid
    selected = rng.random(len(polygons)) < 0.5
    mask = polygon_bits(selected, index.num_words)
    assert np.array_equal(_unpack(contained_bits(index, points, mask), len(polygons)), official & selected)
    assert np.array_equal(_unpack(contained_bits(index, points), len(polygons)), official)


def test_more_than_64_polygons_across_tiles():
    rng = np.random.default_rng(3)
    squares = [shapely.affinity.rotate(shapely.box(i * 3.1, j * 3.1, i * 3.1 + 2.9, j * 3.1 + 2.9), 11 * i + j)
               for i in range(12) for j in range(12)]  # 144 polygons, ~3 m apart: many per tile
    polygons = np.empty(len(squares), dtype=object)
    polygons[:] = [shapely.affinity.translate(p, *ORIGIN) for p in squares]
    points = np.concatenate([ORIGIN + rng.uniform(-5, 42, (40000, 2)), shapely.get_coordinates(polygons)])
    index = index_polygons(polygons, ORIGIN + 18.0, half_extent=64.0)
    assert index.num_words == 3 and index.grid.shape[0] % TILE_ROWS == 0 and index.grid.shape[1] % TILE_COLS == 0
    assert np.array_equal(_unpack(contained_bits(index, points), len(polygons)), _official(polygons, points))
