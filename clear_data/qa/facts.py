"""The grounded facts of one scene: every QA answer is a rendering of one of these.

Each fact comes from the tables through a rule stated here or in the module it calls
(:mod:`~clear_data.qa.objects`, :mod:`~clear_data.qa.route`), so an answer can be checked
against the tables it came from:

* ``road_type`` — ``junction`` when the rear axle is on the route's junction connector or inside
  an intersection polygon; else ``car_park`` inside a car-park polygon; else
  ``approaching_junction`` when the route's next junction starts within ``junction_horizon_m``;
  else ``road``;
* ``signal`` — the light of the lane connector the ego takes at that junction (``none`` without
  a junction ahead or without a light entry);
* ``lead`` — nearest vehicle in the path (:func:`~clear_data.qa.objects.lead_vehicle`);
* ``vrus`` — pedestrians / bicycles near the path (:func:`~clear_data.qa.objects.path_users`);
* ``influential`` — the nearest of: the lead vehicle (its gap), the nearest VRU within
  ``conflict_half_width_m`` of the path, the red light ahead (its stop line), within
  ``influential_horizon_m``; ties go to the light, then pedestrians, bicycles, vehicles; ``none``
  when nothing is that close;
* ``maneuver`` — ``scenes.maneuver``; ``stop_go`` — ``stop`` when that maneuver is ``stop``;
* ``plan`` — ``scenes.future_poses``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import SceneError
from clear_data.qa.config import QaConfig
from clear_data.qa.context import QaMap, SceneObservation
from clear_data.qa.objects import LeadVehicle, PathUsers, ego_path, lead_vehicle, path_users
from clear_data.qa.route import NO_SIGNAL, RED, RouteJunction, in_area, route_junction

ROAD_TYPES = ("junction", "approaching_junction", "road", "car_park")
SIGNALS = (RED, "green", NO_SIGNAL)
INFLUENTIAL = ("traffic_light", "pedestrian", "bicycle", "vehicle", "none")  # tie order first
STOP, GO = "stop", "go"


@dataclass(frozen=True, eq=False)
class SceneFacts:
    token: str
    road_type: str  # ROAD_TYPES
    junction: RouteJunction | None  # the route's next junction within the horizon
    signal: str  # SIGNALS
    lead: LeadVehicle | None
    vrus: PathUsers
    influential: str  # INFLUENTIAL
    influential_distance_m: float | None  # from the front bumper; None for "none"
    maneuver: str
    stop_go: str  # stop | go
    plan: np.ndarray  # (8, 3) expert future, current rear-axle frame


def _influential(lead: LeadVehicle | None, vrus: PathUsers, junction: RouteJunction | None,
                 config: QaConfig) -> tuple[str, float | None]:
    candidates = []
    if junction is not None and junction.signal == RED and not junction.inside:
        candidates.append(("traffic_light", junction.distance_m))
    conflicts = [k for k in range(vrus.count) if vrus.lateral_m[k] <= config.conflict_half_width_m]
    if conflicts:  # nearest first already
        candidates.append((vrus.categories[conflicts[0]], vrus.distances_m[conflicts[0]]))
    if lead is not None:
        candidates.append(("vehicle", lead.gap_m))
    candidates = [c for c in candidates if c[1] <= config.influential_horizon_m]
    if not candidates:
        return "none", None
    kind, distance = min(candidates, key=lambda c: (c[1], INFLUENTIAL.index(c[0])))
    return kind, float(distance)


def scene_facts(obs: SceneObservation, qmap: QaMap, config: QaConfig) -> SceneFacts:
    """The facts of one scene; a non-finite expert future or box is a :class:`SceneError`."""
    for name, value in (("future_poses", obs.future), ("ego_pose", obs.ego_pose), ("agents.box", obs.agent_box)):
        if not np.isfinite(value).all():
            raise SceneError(obs.token, f"{name} holds non-finite values")
    path = ego_path(obs.future, config.path_length_m)  # (P, 2)
    junction = route_junction(obs, qmap, path, config)
    if (junction is not None and junction.inside) or in_area(qmap.api.intersections, obs):
        road_type = "junction"
    elif in_area(qmap.api.carparks, obs):
        road_type = "car_park"
    elif junction is not None:
        road_type = "approaching_junction"
    else:
        road_type = "road"
    signal = junction.signal if junction is not None else NO_SIGNAL
    lead = lead_vehicle(obs.agent_category, obs.agent_track, obs.agent_box, obs.agent_velocity, path, config)
    vrus = path_users(obs.agent_category, obs.agent_track, obs.agent_box, path, config)
    influential, distance = _influential(lead, vrus, junction, config)
    return SceneFacts(obs.token, road_type, junction, signal, lead, vrus, influential, distance, obs.maneuver,
                      STOP if obs.maneuver == STOP else GO, np.asarray(obs.future, dtype=np.float64))
