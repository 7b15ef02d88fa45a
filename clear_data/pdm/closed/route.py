"""PDM-Closed's route: route dicts (spec pdm-score-v1.md §2.1) and route correction (§2.2).

The correction repairs the logged roadblock list: it finds the roadblock the ego starts in,
links it to the route by breadth-first search when it is off-route, fills gaps between
consecutive route blocks, and cuts the route where it loops back over an intersection. The
BFS copies the official one exactly, including its quirks (no visited set, parents keyed by
``id_depth`` so the *last* expander at a level wins), but runs in O(depth × blocks) by keeping,
per level, the distinct blocks in first-occurrence and in last-occurrence order instead of the
exponentially growing queue with duplicates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely

from clear_data.errors import MapError
from clear_data.geometry import wrap
from clear_data.maps.api import ROADBLOCK, ROADBLOCK_CONNECTOR, MapApi

HEADING_ERROR_THRESHOLD = np.pi / 4  # rad
DISPLACEMENT_ERROR_THRESHOLD = 3.0  # m
PROXIMITY_RADIUS = 1.0  # m, square half-width around the rear axle
BFS_DEPTH_BACKWARD = 15
BFS_DEPTH_FORWARD = 30
LOOP_OVERLAP_AREA = 1.0  # m²


@dataclass(frozen=True)
class RouteDicts:
    """NAVSIM's ``_route_roadblock_dict`` and ``_route_lane_dict``: ids in insertion order, with map rows."""

    roadblock_ids: tuple[str, ...]
    roadblock_rows: np.ndarray  # (R,) int64 BlockGraph rows
    lane_ids: tuple[str, ...]  # lanes and lane connectors of those blocks
    lane_rows: np.ndarray  # (L,) int64 LaneGraph rows

    def __post_init__(self) -> None:
        object.__setattr__(self, "_lane_index", {lane: i for i, lane in enumerate(self.lane_ids)})

    def has_lane(self, lane_id: str) -> bool:
        return lane_id in self._lane_index

    def lane_row(self, lane_id: str) -> int:
        return int(self.lane_rows[self._lane_index[lane_id]])


def block_id(map_api: MapApi, row: int) -> str:
    return str(int(map_api.blocks.ids[row]))


def lane_id(map_api: MapApi, row: int) -> str:
    return str(int(map_api.lanes.ids[row]))


def lane_discrete_path(map_api: MapApi, lane_row: int) -> np.ndarray:
    """(n, 3) baseline vertices with nuPlan's headings: towards the next vertex, the last repeats."""
    baseline = map_api.lanes.baseline[lane_row]
    if baseline is None:
        raise MapError(f"{map_api.location}: lane {lane_id(map_api, lane_row)} has no baseline path")
    xy = shapely.get_coordinates(baseline)  # (n, 2)
    d = np.diff(xy, axis=0)
    # libm atan2, as numpy 1.x computed it: numpy 2's SIMD arctan2 differs by an ulp for ~7% of inputs
    heading = [math.atan2(dy, dx) for dx, dy in d.tolist()]
    return np.column_stack([xy, np.array(heading + heading[-1:])])


def load_route(map_api: MapApi, roadblock_ids: Sequence[str]) -> RouteDicts:
    """``_load_route_dicts``: dedupe keeping first occurrences, roadblock before connector lookup."""
    blocks: dict[str, int] = {}
    lanes: dict[str, int] = {}
    for rid in dict.fromkeys(roadblock_ids):
        row = map_api.blocks.lookup(rid)
        if row < 0:
            raise MapError(f"{map_api.location}: route roadblock {rid!r} is neither a roadblock nor a roadblock connector")
        blocks[block_id(map_api, row)] = row
        for lane_row in map_api.blocks.interior[row]:
            lanes[lane_id(map_api, int(lane_row))] = int(lane_row)
    return RouteDicts(
        tuple(blocks), np.fromiter(blocks.values(), np.int64, len(blocks)), tuple(lanes), np.fromiter(lanes.values(), np.int64, len(lanes))
    )


def current_roadblock_candidates(map_api: MapApi, rear_axle: np.ndarray, route: RouteDicts) -> tuple[int, list[int]]:
    """``get_current_roadblock_candidates``: (best block row, candidate block rows)."""
    x, y, heading = (float(v) for v in rear_axle[:3])
    rows = [int(r) for r in map_api.proximal_blocks(x, y, PROXIMITY_RADIUS)]
    if not rows:
        rows = [r for r in (map_api.nearest_block(x, y, kind) for kind in (ROADBLOCK, ROADBLOCK_CONNECTOR)) if r >= 0]
    if not rows:
        raise MapError(f"{map_api.location}: no roadblock near the ego at ({x}, {y})")
    on_route: list[int] = []
    on_route_d: list[float] = []
    off_route: list[int] = []
    off_route_d: list[float] = []
    block_d: list[float] = []
    ego = np.array([x, y])
    on_route_ids = set(route.roadblock_ids)
    for row in rows:
        best_d = np.inf
        on = block_id(map_api, row) in on_route_ids
        for lane_row in map_api.blocks.interior[row]:
            path = lane_discrete_path(map_api, int(lane_row))
            dist = ((path[:, :2] - ego[None, :]) ** 2.0).sum(axis=-1) ** 0.5  # (n,)
            k = int(np.argmin(dist))
            heading_error = abs(float(wrap(path[k, 2] - heading)))
            d = float(dist[k])
            best_d = min(best_d, d)
            if heading_error < HEADING_ERROR_THRESHOLD and d < DISPLACEMENT_ERROR_THRESHOLD:
                (on_route if on else off_route).append(row)
                (on_route_d if on else off_route_d).append(d)
        block_d.append(best_d)
    if on_route:
        return on_route[int(np.argmin(on_route_d))], on_route
    if off_route:
        return off_route[int(np.argmin(off_route_d))], off_route
    return rows[int(np.argmin(block_d))], rows


def bfs_roadblocks(map_api: MapApi, start_row: int, target_ids: Sequence[str], max_depth: int, forward: bool) -> list[int] | None:
    """``BreadthFirstSearchRoadBlock.search``: block rows of the found path in driving order, or None.

    Level d of the official queue is a list with duplicates. Only two orders of it matter: the
    first occurrence decides which target is popped first, and the last occurrence of a block's
    predecessors decides its recorded parent (later writes to ``parent[id_depth]`` win).
    """
    edges = map_api.blocks.outgoing if forward else map_api.blocks.incoming
    targets = set(target_ids)
    first, last = [start_row], [start_row]
    parents: list[dict[int, int]] = [{}]  # parents[d-1][row] = parent row at level d-1 (levels from 1)
    found = None
    for depth in range(1, max_depth + 1):
        hit = next((row for row in first if block_id(map_api, row) in targets), None)
        if hit is not None:
            found = (hit, depth)
            break
        seen: set[int] = set()
        next_first: list[int] = []
        for row in first:
            for nb in edges[row]:
                nb = int(nb)
                if nb not in seen:
                    seen.add(nb)
                    next_first.append(nb)
        if not next_first:
            break
        position: dict[int, int] = {}
        parent: dict[int, int] = {}
        k = 0
        for row in last:
            for nb in edges[row]:
                position[int(nb)], parent[int(nb)] = k, row
                k += 1
        first, last = next_first, sorted(position, key=position.__getitem__)
        parents.append(parent)
    if found is None:
        return None
    row, depth = found
    path = [row]
    while depth > 1:
        row = parents[depth - 1][row]
        depth -= 1
        path.append(row)
    return path[::-1] if forward else path


def _remove_route_loops(map_api: MapApi, rows: list[int]) -> list[int]:
    """Cut the route before the first roadblock connector overlapping an earlier one by > 1 m²."""
    stored: dict[str, object] = {}
    for idx, row in enumerate(rows):
        if map_api.blocks.kind[row] != ROADBLOCK_CONNECTOR:
            continue
        polygon = map_api.blocks.polygon[row]
        if stored:
            previous = np.asarray(list(stored.values()), dtype=object)
            if np.any(shapely.area(shapely.intersection(previous, polygon)) > LOOP_OVERLAP_AREA):
                return rows[:idx]  # idx > 0 here: the first connector only seeds the map
        stored[block_id(map_api, row)] = polygon
    return rows


def correct_route(map_api: MapApi, route: RouteDicts, rear_axle: np.ndarray) -> list[str]:
    """``route_roadblock_correction``: corrected roadblock ids (load them again with ``load_route``)."""
    start_row, start_candidates = current_roadblock_candidates(map_api, rear_axle, route)
    candidate_ids = [block_id(map_api, r) for r in start_candidates]
    rows = [int(r) for r in route.roadblock_rows]
    ids = list(route.roadblock_ids)

    # Fix 1: the ego starts off-route
    if block_id(map_api, start_row) not in ids:
        path = bfs_roadblocks(map_api, rows[0], candidate_ids, BFS_DEPTH_BACKWARD, forward=False)
        if path is not None:
            rows = path[:-1] + rows
        else:
            path = bfs_roadblocks(map_api, start_row, ids[:3], BFS_DEPTH_FORWARD, forward=True)
            if path is not None:
                end = ids.index(block_id(map_api, path[-1]))
                rows = path + rows[end + 1:]
        ids = [block_id(map_api, r) for r in rows]

    # Fix 2: consecutive blocks that are not linked
    inserts: dict[int, list[int]] = {}
    for i in range(len(rows) - 1):
        incoming = {block_id(map_api, int(r)) for r in map_api.blocks.incoming[rows[i + 1]]}
        if ids[i] in incoming:
            continue
        path = bfs_roadblocks(map_api, rows[i], [ids[i + 1]], BFS_DEPTH_FORWARD, forward=True)
        if path is not None and len(path) >= 3:
            inserts[i] = path[1:-1]
    offset = 1
    for i, path in inserts.items():
        rows[i + offset:i + offset] = path
        offset += len(path)

    # Fix 3: loops
    rows = _remove_route_loops(map_api, rows)
    return [block_id(map_api, r) for r in rows]
