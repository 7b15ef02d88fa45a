"""The map as the PDM stages see it: lane graph, block graph and area polygons from the map tables.

Lanes and lane connectors form one node array (``LaneGraph``), roadblocks and roadblock
connectors one block array (``BlockGraph``), mirroring nuPlan's alternating graphs. Every edge
list is in GeoPackage row order, because PDM-Closed's BFS/Dijkstra tie-breaking depends on it.
Ids are the integer fids; NAVSIM's string ids are ``str(id)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow.compute as pc
import shapely

from clear_data.errors import MapError
from clear_data.tables import Dataset

LANE, LANE_CONNECTOR = 0, 1
ROADBLOCK, ROADBLOCK_CONNECTOR = 0, 1


def _edges(keys: np.ndarray, targets: np.ndarray, n: int) -> list[np.ndarray]:
    """For each of n sources, the target rows whose key is that source, in row order."""
    out = [[] for _ in range(n)]
    for row, key in enumerate(keys):
        if key >= 0:
            out[key].append(targets[row])
    return [np.asarray(v, dtype=np.int64) for v in out]


def _rows(ids: np.ndarray, lookup: np.ndarray) -> np.ndarray:
    """Row of each value of ``lookup`` in ``ids`` (-1 where absent)."""
    order = np.argsort(ids, kind="stable")
    pos = np.searchsorted(ids[order], lookup)
    pos = np.clip(pos, 0, max(len(ids) - 1, 0))
    found = len(ids) > 0
    rows = np.where(found & (ids[order][pos] == lookup) if found else np.zeros(len(lookup), bool), order[pos] if found else -1, -1)
    return rows.astype(np.int64)


@dataclass(frozen=True)
class LaneGraph:
    """Lanes (rows 0…L-1) then lane connectors (rows L…L+C-1)."""

    ids: np.ndarray  # (n,) int64 fid
    kind: np.ndarray  # (n,) int8 LANE | LANE_CONNECTOR
    block: np.ndarray  # (n,) int64 row in BlockGraph (-1 if the parent is missing)
    polygon: np.ndarray  # (n,) shapely Polygon
    baseline: np.ndarray  # (n,) shapely LineString (None if missing)
    speed_limit: np.ndarray  # (n,) float64, NaN = no limit
    outgoing: list[np.ndarray]  # node rows
    incoming: list[np.ndarray]
    has_traffic_light: np.ndarray  # (n,) bool (connectors with stop lines)

    def row(self, node_id: int, kind: int) -> int:
        rows = np.flatnonzero((self.ids == node_id) & (self.kind == kind))
        return int(rows[0]) if len(rows) else -1


@dataclass(frozen=True)
class BlockGraph:
    """Roadblocks (rows 0…B-1) then roadblock connectors."""

    ids: np.ndarray  # (m,) int64
    kind: np.ndarray  # (m,) int8 ROADBLOCK | ROADBLOCK_CONNECTOR
    polygon: np.ndarray  # (m,) shapely Polygon
    interior: list[np.ndarray]  # lane-graph rows, in lane / connector row order
    incoming: list[np.ndarray]  # block rows
    outgoing: list[np.ndarray]
    tree: shapely.STRtree

    def row(self, block_id: int, kind: int) -> int:
        rows = np.flatnonzero((self.ids == block_id) & (self.kind == kind))
        return int(rows[0]) if len(rows) else -1

    def lookup(self, block_id: str) -> int:
        """NAVSIM's ``get_map_object(id, ROADBLOCK) or get_map_object(id, ROADBLOCK_CONNECTOR)``; -1 if neither."""
        try:
            value = int(block_id)
        except (TypeError, ValueError):
            return -1
        row = self.row(value, ROADBLOCK)
        return row if row >= 0 else self.row(value, ROADBLOCK_CONNECTOR)


@dataclass(frozen=True)
class MapApi:
    location: str
    lanes: LaneGraph
    blocks: BlockGraph
    intersection_ids: np.ndarray  # (I,) int64
    intersections: np.ndarray  # (I,) Polygon
    carpark_ids: np.ndarray
    carparks: np.ndarray

    def proximal_blocks(self, x: float, y: float, radius: float) -> np.ndarray:
        """Block rows whose polygon intersects the square ±radius (roadblocks first, each in row order)."""
        square = shapely.box(x - radius, y - radius, x + radius, y + radius)
        return np.sort(self.blocks.tree.query(square, predicate="intersects"))

    def nearest_block(self, x: float, y: float, kind: int) -> int:
        """Row of the block of ``kind`` nearest to the point (first on ties), -1 if the layer is empty."""
        rows = np.flatnonzero(self.blocks.kind == kind)
        if not len(rows):
            return -1
        d = shapely.distance(self.blocks.polygon[rows], shapely.points(x, y))
        return int(rows[np.argmin(d)])

    def areas_near(self, x: float, y: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows of intersections and of car parks intersecting the square ±radius."""
        square = shapely.box(x - radius, y - radius, x + radius, y + radius)
        return (np.flatnonzero(shapely.intersects(self.intersections, square)),
                np.flatnonzero(shapely.intersects(self.carparks, square)))


def _geoms(column) -> np.ndarray:
    values = column.combine_chunks()
    out = np.full(len(values), None, dtype=object)
    valid = ~np.asarray(pc.is_null(values).to_numpy(zero_copy_only=False))
    if valid.any():
        out[valid] = shapely.from_wkb(np.asarray(values.drop_null().to_pylist(), dtype=object))
    return out


def _ints(column, fill: int = -1) -> np.ndarray:
    return np.asarray(column.combine_chunks().fill_null(fill).to_numpy(zero_copy_only=False), dtype=np.int64)


def build_map_api(dataset: Dataset, location: str) -> MapApi:
    import pyarrow.dataset as ds

    flt = ds.field("location") == location
    lanes = dataset.read("map_lanes", filter=flt)
    conns = dataset.read("map_lane_connectors", filter=flt)
    blocks = dataset.read("map_roadblocks", filter=flt)
    bconns = dataset.read("map_roadblock_connectors", filter=flt)
    areas = dataset.read("map_areas", filter=flt)
    if lanes.num_rows == 0:
        raise MapError(f"{dataset.root}: no map tables for location {location!r} (ingest its map first)")
    L, C, B, BC = lanes.num_rows, conns.num_rows, blocks.num_rows, bconns.num_rows

    block_ids = np.concatenate([_ints(blocks["roadblock_id"]), _ints(bconns["roadblock_connector_id"])])
    block_kind = np.concatenate([np.zeros(B, np.int8), np.ones(BC, np.int8)])
    lane_ids = _ints(lanes["lane_id"])
    conn_ids = _ints(conns["lane_connector_id"])
    node_ids = np.concatenate([lane_ids, conn_ids])
    node_kind = np.concatenate([np.zeros(L, np.int8), np.ones(C, np.int8)])

    lane_block = _rows(block_ids[:B], _ints(lanes["roadblock_id"]))
    conn_block = _rows(block_ids[B:], _ints(conns["roadblock_connector_id"]))
    conn_block = np.where(conn_block >= 0, conn_block + B, -1)
    exit_lane = _rows(lane_ids, _ints(conns["exit_lane_id"]))  # connector -> predecessor lane row
    entry_lane = _rows(lane_ids, _ints(conns["entry_lane_id"]))
    conn_rows = np.arange(L, L + C)
    lane_out = _edges(exit_lane, conn_rows, L)  # lane -> connectors leaving it
    lane_in = _edges(entry_lane, conn_rows, L)
    conn_out = [np.array([e], np.int64) if e >= 0 else np.zeros(0, np.int64) for e in entry_lane]
    conn_in = [np.array([e], np.int64) if e >= 0 else np.zeros(0, np.int64) for e in exit_lane]
    speed = np.concatenate([
        lanes["speed_limit_mps"].combine_chunks().fill_null(np.nan).to_numpy(zero_copy_only=False),
        conns["speed_limit_mps"].combine_chunks().fill_null(np.nan).to_numpy(zero_copy_only=False),
    ]).astype(np.float64)
    stop_counts = pc.list_value_length(conns["traffic_light_stop_line_ids"].combine_chunks()).to_numpy(zero_copy_only=False)
    lane_graph = LaneGraph(
        ids=node_ids,
        kind=node_kind,
        block=np.concatenate([lane_block, conn_block]),
        polygon=np.concatenate([_geoms(lanes["polygon"]), _geoms(conns["polygon"])]),
        baseline=np.concatenate([_geoms(lanes["baseline_path"]), _geoms(conns["baseline_path"])]),
        speed_limit=speed,
        outgoing=lane_out + conn_out,
        incoming=lane_in + conn_in,
        has_traffic_light=np.concatenate([np.zeros(L, bool), stop_counts > 0]),
    )
    block_rows = np.arange(B, B + BC)
    from_block = _rows(block_ids[:B], _ints(bconns["from_roadblock_id"]))
    to_block = _rows(block_ids[:B], _ints(bconns["to_roadblock_id"]))
    interior = _edges(lane_block, np.arange(L), B) + _edges(np.where(conn_block >= 0, conn_block - B, -1), conn_rows, BC)
    polygons = np.concatenate([_geoms(blocks["polygon"]), _geoms(bconns["polygon"])])
    block_graph = BlockGraph(
        ids=block_ids,
        kind=block_kind,
        polygon=polygons,
        interior=interior,
        incoming=_edges(to_block, block_rows, B) + [np.array([f], np.int64) if f >= 0 else np.zeros(0, np.int64) for f in from_block],
        outgoing=_edges(from_block, block_rows, B) + [np.array([t], np.int64) if t >= 0 else np.zeros(0, np.int64) for t in to_block],
        tree=shapely.STRtree(polygons),
    )
    layer = np.asarray(areas["layer"].to_pylist(), dtype=object)
    area_ids = _ints(areas["area_id"])
    area_geoms = _geoms(areas["polygon"])
    isect, park = layer == "intersections", layer == "carpark_areas"
    return MapApi(location, lane_graph, block_graph, area_ids[isect], area_geoms[isect], area_ids[park], area_geoms[park])


def load_map_api(dataset: Dataset, location: str) -> MapApi:
    """The map of one location, built from the dataset's map tables (a few hundred ms: keep it; see ``MapCache``)."""
    return build_map_api(dataset, location)


class MapCache:
    """The maps one task needs, each built once: owned by the task that uses it, never global."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset
        self._maps: dict[str, MapApi] = {}

    def get(self, location: str) -> MapApi:
        if location not in self._maps:
            self._maps[location] = build_map_api(self.dataset, location)
        return self._maps[location]
