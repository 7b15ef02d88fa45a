"""PDM drivable-area map (spec §3) and its queries, answered by an exact, lazily classified grid index (``point_index``).

``points_in_polygons`` / ``is_in_layer`` must equal shapely ``contains`` (strict interior) for every
point, yet a pool asks about ~400k points; see ``clear_data.pdm.spatial.point_index`` for how.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.maps import api as mapapi
from clear_data.pdm import config
from clear_data.pdm.records import DrivableMap
from clear_data.pdm.spatial.point_index import PointIndex, index_polygons, polygon_bits
from clear_data.pdm.spatial.point_index import contained_bits as _contained_bits


def build_drivable_map(map_api: mapapi.MapApi, ego_center_xy, radius: float = 100.0) -> DrivableMap:
    """Roadblocks, their lanes, roadblock connectors' lane connectors, intersections, car parks (this order)."""
    x, y = (float(v) for v in ego_center_xy)
    blocks = map_api.proximal_blocks(x, y, radius)  # roadblocks first, row order
    roadblocks = blocks[map_api.blocks.kind[blocks] == mapapi.ROADBLOCK]
    connectors = blocks[map_api.blocks.kind[blocks] == mapapi.ROADBLOCK_CONNECTOR]
    isect, parks = map_api.areas_near(x, y, radius)
    lanes = map_api.lanes
    tokens: list[str] = [str(v) for v in map_api.blocks.ids[roadblocks]]
    types: list[int] = [config.ROADBLOCK] * len(roadblocks)
    polygons: list[object] = list(map_api.blocks.polygon[roadblocks])
    for rows, kind in ((roadblocks, config.LANE), (connectors, config.LANE_CONNECTOR)):
        for row in rows:
            interior = map_api.blocks.interior[row]
            tokens += [str(v) for v in lanes.ids[interior]]
            types += [kind] * len(interior)
            polygons += list(lanes.polygon[interior])
    tokens += [str(v) for v in map_api.intersection_ids[isect]] + [str(v) for v in map_api.carpark_ids[parks]]
    types += [config.INTERSECTION] * len(isect) + [config.CARPARK_AREA] * len(parks)
    polygons += list(map_api.intersections[isect]) + list(map_api.carparks[parks])
    polygon_array = np.empty(len(polygons), dtype=object)
    polygon_array[:] = polygons
    return DrivableMap(np.asarray(tokens, dtype=object), np.asarray(types, dtype=np.int64), polygon_array)


@dataclass(frozen=True)
class DrivableIndex:
    """A DrivableMap with its point index; build once per scene with ``index_drivable_map``."""

    map: DrivableMap
    points: PointIndex  # its ``polygons`` are the map's, ``num_words`` the bitmask width

    def type_bits(self, types) -> np.ndarray:
        """(W,) mask of the polygons whose type is in ``types``."""
        return polygon_bits(np.isin(self.map.types, list(types)), self.points.num_words)

    def token_bits(self, tokens) -> np.ndarray:
        """(W,) mask of the polygons whose token is in ``tokens``."""
        return polygon_bits(np.isin(self.map.tokens.astype(str), np.asarray(list(tokens), dtype=str)), self.points.num_words)


def index_drivable_map(dmap: DrivableMap, center_xy, half_extent: float = 128.0, cell: float = 0.25) -> DrivableIndex:
    """Index the map's polygons on a grid over ±half_extent of ``center_xy`` (the initial ego centre).

    Cheap (a few ms): grid tiles are classified when queries first touch them, and remembered.
    """
    return DrivableIndex(dmap, index_polygons(dmap.polygons, center_xy, half_extent, cell))


def contained_bits(index: DrivableIndex, points, mask: np.ndarray | None = None) -> np.ndarray:
    """Bitmask of the map polygons strictly containing each point (only ``mask`` ones if given).  (..., 2) → (..., W)"""
    return _contained_bits(index.points, points, mask)


def bits_to_bool(bits: np.ndarray, num_polygons: int) -> np.ndarray:
    """(..., W) uint64 → (P, ...) bool, the layout of PDMDrivableMap.points_in_polygons."""
    flags = np.unpackbits(np.ascontiguousarray(bits).view(np.uint8), axis=-1, bitorder="little")[..., :num_polygons]
    return np.moveaxis(flags.astype(bool), -1, 0)


def points_in_polygons(index: DrivableIndex, points) -> np.ndarray:
    """(P, ...) bool: polygon p strictly contains the point (shapely ``contains`` semantics)."""
    return bits_to_bool(contained_bits(index, points), len(index.map.polygons))


def any_bit(bits: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(..., W) bits & (W,) mask → (...) bool: any selected polygon is set."""
    return (bits & mask).any(axis=-1)


def is_in_layer(index: DrivableIndex, points, layer: int) -> np.ndarray:
    """Points strictly inside a polygon of ``layer`` (STRtree ``within`` in PDMDrivableMap).  (..., 2) → (...)"""
    mask = index.type_bits([layer])
    points = np.asarray(points, dtype=np.float64)
    if not mask.any():
        return np.zeros(points.shape[:-1], dtype=bool)
    return any_bit(contained_bits(index, points, mask), mask)


def intersects(dmap: DrivableMap, geometry) -> list[str]:
    """Tokens of the polygons intersecting ``geometry`` (boundary included), in STRtree query order."""
    tree = shapely.STRtree(dmap.polygons, node_capacity=10)
    return [str(dmap.tokens[i]) for i in tree.query(geometry, predicate="intersects")]
