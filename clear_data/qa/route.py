"""The junction on the ego's route and the signal that governs the ego there.

The route (``scenes.roadblock_ids``) lists roadblocks and roadblock connectors in driving order.
The ego is placed on it (the first route element whose polygon contains the rear axle, else the
nearest); the next roadblock connector inside an intersection, from there on, is the route's
junction. Of its lane connectors, the one the ego takes is the one whose start (stop line) lies
nearest the ego path — the expert future, so a lane change before the junction picks the lane it
changes into — or, when the ego is already on the junction, the connector under it. Its light
state in the current frame (``traffic_lights``) is the signal; a connector without a light
entry has none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.geometry import EGO_FRONT_LENGTH, absolute_to_relative
from clear_data.maps.api import ROADBLOCK_CONNECTOR
from clear_data.qa.config import QaConfig
from clear_data.qa.context import QaMap, SceneObservation
from clear_data.qa.objects import project

RED, GREEN, NO_SIGNAL = "red", "green", "none"


@dataclass(frozen=True)
class RouteJunction:
    inside: bool  # the ego is on the junction's lane connector now
    distance_m: float  # front bumper to the connector's start along x (0 when inside or at the line)
    connector_id: str  # the lane connector the ego takes
    signal: str  # red | green | none


def route_position(obs: SceneObservation, qmap: QaMap) -> tuple[list[int], int]:
    """Block rows of the route elements found on the map, and the index of the ego's element (-1: none)."""
    blocks = qmap.api.blocks
    rows = [r for r in (blocks.lookup(b) for b in obs.route) if r >= 0]
    if not rows:
        return rows, -1
    x, y = float(obs.ego_pose[0]), float(obs.ego_pose[1])
    polygons = blocks.polygon[np.asarray(rows)]
    inside = np.flatnonzero(shapely.contains_xy(polygons, x, y))
    if len(inside):
        return rows, int(inside[0])
    return rows, int(np.argmin(shapely.distance(polygons, shapely.points(x, y))))


def route_junction(obs: SceneObservation, qmap: QaMap, path: np.ndarray, config: QaConfig) -> RouteJunction | None:
    """The next junction on the route within ``junction_horizon_m`` (None when there is none)."""
    rows, here = route_position(obs, qmap)
    blocks = qmap.api.blocks
    ahead = [i for i in range(max(here, 0), len(rows))
             if here >= 0 and blocks.kind[rows[i]] == ROADBLOCK_CONNECTOR and qmap.junction_block[rows[i]]]
    if not ahead:
        return None
    block = rows[ahead[0]]
    inside = ahead[0] == here
    conns = [c for c in (qmap.connector(int(r)) for r in blocks.interior[block]) if c >= 0]
    conns = [c for c in conns if np.isfinite(qmap.conn_start[c, :2]).all()]
    if not conns:
        return None
    conns_arr = np.asarray(conns)
    start = absolute_to_relative(qmap.conn_start[conns_arr], obs.ego_pose)  # (C, 3) ego frame
    if inside:
        polygons = qmap.api.lanes.polygon[qmap.conn_rows[conns_arr]]
        point = shapely.points(float(obs.ego_pose[0]), float(obs.ego_pose[1]))
        pick = int(np.argmin(shapely.distance(polygons, point)))  # 0 for the connector under the ego
        distance = 0.0
    else:
        _, d = project(start[:, :2], path)
        pick = int(np.argmin(d))  # first in map order on ties
        distance = max(float(start[pick, 0]) - EGO_FRONT_LENGTH, 0.0)
        if distance > config.junction_horizon_m:
            return None
    conn_id = str(qmap.conn_ids[conns_arr[pick]])
    state = obs.lights.get(conn_id)
    return RouteJunction(inside, distance, conn_id, NO_SIGNAL if state is None else RED if state else GREEN)


def in_area(polygons: np.ndarray, obs: SceneObservation) -> bool:
    """Whether the rear axle lies inside any of the polygons (intersections, car parks)."""
    if not len(polygons):
        return False
    return bool(shapely.contains_xy(polygons, float(obs.ego_pose[0]), float(obs.ego_pose[1])).any())
