"""PDM-Closed's starting lane (spec pdm-score-v1.md §2.3) and Dijkstra centreline (§2.4).

The centreline is the concatenation of the baseline vertices of the lanes Dijkstra finds from
the starting lane to the roadblock 30 blocks down the corrected route. Its vertices are the
metric cache's ``centerline`` and the paths the 15 proposals follow.
"""

from __future__ import annotations

import numpy as np
import shapely

from clear_data.errors import MapError
from clear_data.geometry import ego_center_pose, ego_corners, wrap
from clear_data.maps.api import MapApi
from clear_data.pdm.closed.route import RouteDicts, block_id, lane_discrete_path
from clear_data.pdm.records import DrivableMap
from clear_data.pdm.spatial.drivable import intersects as drivable_intersects

DIJKSTRA_SEARCH_DEPTH = 30  # roadblocks


def starting_lane(map_api: MapApi, route: RouteDicts, drivable: DrivableMap, rear_axle: np.ndarray) -> int:
    """``_get_starting_lane``: LaneGraph row of the on-route lane the proposals start from."""
    rear_axle = np.asarray(rear_axle, dtype=np.float64)
    ego_xy, ego_heading = rear_axle[:2], float(rear_axle[2])
    rows, errors = [], []
    for token in drivable_intersects(drivable, shapely.points(ego_xy)):
        if not route.has_lane(token):
            continue
        row = route.lane_row(token)
        path = lane_discrete_path(map_api, row)
        dist = ((ego_xy[None, :] - path[:, :2]) ** 2).sum(axis=-1) ** 0.5
        rows.append(row)
        errors.append(abs(float(wrap(path[int(np.argmin(dist)), 2] - ego_heading))))
    if rows:
        return rows[int(np.argmin(errors))]

    center = shapely.points(ego_center_pose(rear_axle)[:2])
    footprint = shapely.polygons(ego_corners(rear_axle))
    best, best_distance = -1, np.inf
    for row in route.lane_rows:
        polygon = map_api.lanes.polygon[row]
        if shapely.contains(polygon, center):
            return int(row)
        distance = float(shapely.distance(polygon, footprint))
        if distance < best_distance:
            best, best_distance = int(row), distance
    if best < 0:
        raise MapError(f"{map_api.location}: the route {route.roadblock_ids} has no lanes to start from")
    return best


def centerline_lanes(map_api: MapApi, route: RouteDicts, start_row: int, search_depth: int = DIJKSTRA_SEARCH_DEPTH) -> list[int]:
    """``_get_discrete_centerline``'s Dijkstra: LaneGraph rows from the starting lane onwards.

    Costs start at 1 and add each entered lane's baseline length; the frontier is popped by
    (dist, frontier position), so ties go to the earlier entry, as in the official list scan.
    """
    lanes = map_api.lanes
    block = lanes.block[start_row]
    start_block = block_id(map_api, int(block)) if block >= 0 else None
    window_start = route.roadblock_ids.index(start_block) if start_block in route.roadblock_ids else 0
    window = route.roadblock_rows[window_start:window_start + search_depth]
    if not len(window):
        raise MapError(f"{map_api.location}: empty route window for the centreline search")
    target = int(window[-1])
    candidates = set(int(r) for r in route.lane_rows)

    frontier, dist, depth = [start_row], [1.0], [1]
    parent: dict[int, int | None] = {start_row: None}
    expanded: list[int] = []
    expanded_set: set[int] = set()
    expanded_dist: list[float] = []
    expanded_depth: list[int] = []
    end = None
    while frontier:
        i = min(range(len(dist)), key=dist.__getitem__)  # first minimum
        current, d, k = frontier.pop(i), dist.pop(i), depth.pop(i)
        if lanes.block[current] == target:
            end = current
            break
        expanded.append(current)
        expanded_set.add(current)
        expanded_dist.append(d)
        expanded_depth.append(k)
        for nxt in lanes.outgoing[current]:
            nxt = int(nxt)
            if nxt not in candidates:
                continue
            alt = d + float(lanes.baseline[nxt].length)
            if nxt not in expanded_set and nxt not in frontier:
                parent[nxt] = current
                frontier.append(nxt)
                dist.append(alt)
                depth.append(k + 1)
            elif nxt in frontier:
                j = frontier.index(nxt)
                if alt < dist[j]:
                    parent[nxt] = current
                    dist[j] = alt
                    depth[j] = k + 1
    if end is None:
        deepest = max(expanded_depth)
        at_depth = [i for i, k in enumerate(expanded_depth) if k == deepest]
        end = expanded[min(at_depth, key=expanded_dist.__getitem__)]
    path = [end]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    return path[::-1]


def discrete_centerline(map_api: MapApi, lane_rows: list[int]) -> np.ndarray:
    """(K, 3) concatenated baseline vertices (x, y, raw heading); junction duplicates kept."""
    return np.concatenate([lane_discrete_path(map_api, r) for r in lane_rows], axis=0)
