"""PDM-Closed's own observation: a constant-velocity forecast at 0.2 s (spec pdm-score-v1.md §4.1).

Differs from the ground truth the metric cache scores against: current-frame objects only,
capped per class and by radius, extrapolated along their heading, red lights of the corrected
route added, and objects already overlapping the ego flagged "initially collided" (leader
search, NC and TTC ignore them; v2's traffic-light check does not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.errors import SceneError
from clear_data.geometry import box_corners, ego_center_pose, ego_corners, wrap
from clear_data.maps.api import MapApi
from clear_data.pdm.cache.observation import RED_LIGHT_TOKEN, TYPE_VALUE
from clear_data.pdm.closed.route import RouteDicts
from clear_data.pdm.config import PDM_CLOSED_SAMPLING, PROPOSAL_SAMPLING
from clear_data.pdm.records import Observation, SceneInputs

MAX_OBJECTS = {"vehicle": 50, "pedestrian": 25, "bicycle": 10}  # pdm_object_manager.MAX_DYNAMIC_OBJECTS
MAX_STATIC_OBJECTS = 50
SAMPLE_RES = 2  # steps of 0.1 s per forecast map
STEP_S = PDM_CLOSED_SAMPLING.interval_s
# observation_samples: the proposal horizon + 1 s for TTC if that exceeds the trajectory's, else the trajectory's (50)
_WITH_TTC = PROPOSAL_SAMPLING.num_poses + int(1 / STEP_S)
NUM_SAMPLES = _WITH_TTC if _WITH_TTC > PDM_CLOSED_SAMPLING.num_poses else PDM_CLOSED_SAMPLING.num_poses


@dataclass(frozen=True)
class ClosedObservation:
    """Forecast maps m = 0 … 25 at 0.2·m s; time index i reads map i // 2.

    Columns are the occupancy-map token order: static objects, vehicles, pedestrians, bicycles
    (each by distance), then red lights. ``collided`` columns are ignored by leader search and
    by PDM-Closed's scorer.
    """

    tokens: np.ndarray  # (A,) str
    polygons: np.ndarray  # (M, A) shapely Polygon
    centroids: np.ndarray  # (M, A, 2) polygon centroids
    trees: tuple  # (M,) shapely.STRtree per map (node capacity 10), for query order
    is_red_light: np.ndarray  # (A,) bool
    is_agent: np.ndarray  # (A,) bool (vehicle, pedestrian, bicycle)
    heading: np.ndarray  # (A,) box heading
    speed: np.ndarray  # (A,) |v| of agents, 0 otherwise
    collided: np.ndarray  # (A,) bool
    observation: Observation  # scorer view at 10 Hz indices 0 … 51 (all columns; pass ``collided_tokens`` to the scorer)

    @property
    def collided_tokens(self) -> tuple[str, ...]:
        """``collided_track_ids``: NC and TTC ignore them from the start; v2's TLC does not."""
        return tuple(str(t) for t in self.tokens[self.collided])

    def map_index(self, time_idx: int) -> int:
        return time_idx // SAMPLE_RES


def _objects(scene: SceneInputs, ego_center: np.ndarray, radius: float) -> np.ndarray:
    """Annotation rows the object manager keeps, in occupancy-map order (static, vehicles, pedestrians, bicycles)."""
    rows = scene.annotations(0)
    unknown = set(scene.ann_category[rows]) - set(TYPE_VALUE)
    if unknown:
        raise SceneError(scene.token, f"unknown object categories {sorted(unknown)} (nuPlan TrackedObjectType)")
    rank = np.array([TYPE_VALUE[c] for c in scene.ann_category[rows]], dtype=np.int64)
    rows = rows[np.argsort(rank, kind="stable")]  # TrackedObjects order
    category = scene.ann_category[rows]
    center = scene.ann_pose[rows, :2]
    keep = (category != "ego") & ~(np.hypot(center[:, 0] - ego_center[0], center[:, 1] - ego_center[1]) > radius)
    rows, category, center = rows[keep], category[keep], center[keep]
    dist = ((center - ego_center[None, :]) ** 2.0).sum(axis=-1) ** 0.5

    def nearest(mask: np.ndarray, cap: int) -> np.ndarray:
        idx = np.flatnonzero(mask)
        return rows[idx[np.argsort(dist[idx], kind="stable")][:cap]]

    static = nearest(~scene.ann_is_agent[rows], MAX_STATIC_OBJECTS)
    dynamic = [nearest(category == name, cap) for name, cap in MAX_OBJECTS.items()]
    return np.concatenate([static, *dynamic])


def closed_observation(scene: SceneInputs, map_api: MapApi, route: RouteDicts, radius: float = 100.0) -> ClosedObservation:
    """``PDMObservation.update`` at iteration 0 with the corrected route's lanes."""
    ego = scene.ego_state(0)
    ego_center = ego_center_pose(ego.rear_axle)[:2]
    rows = _objects(scene, ego_center, radius)
    A = len(rows)
    pose = scene.ann_pose[rows]  # (A, 3)
    agent = scene.ann_is_agent[rows]
    corners0 = box_corners(pose, scene.ann_size[rows, 0] / 2.0, scene.ann_size[rows, 1] / 2.0)  # (A, 4, 2)
    velocity = scene.ann_velocity[rows]  # (A, 2) global
    speed = np.where(agent, np.hypot(velocity[:, 0], velocity[:, 1]), 0.0)
    forward = np.abs(wrap(pose[:, 2] - np.arctan2(velocity[:, 1], velocity[:, 0]))) < np.pi / 2
    track_heading = np.where(forward, pose[:, 2], wrap(pose[:, 2] + np.pi))
    dxy = np.where(agent[:, None], np.column_stack([np.cos(track_heading) * speed, np.sin(track_heading) * speed]), 0.0)

    delta_t = np.arange(0, NUM_SAMPLES + SAMPLE_RES, SAMPLE_RES).astype(np.float64) * STEP_S  # (M,)
    M = len(delta_t)
    moved = corners0[None] + np.where(agent[None, :, None, None], delta_t[:, None, None, None] * dxy[None, :, None, :], 0.0)
    object_polygons = shapely.polygons(moved)  # (M, A)

    red_ids = [str(c) for c, is_red in scene.traffic_lights[scene.iteration(0)] if is_red and route.has_lane(str(c))]
    red_polygons = np.empty(len(red_ids), dtype=object)
    red_polygons[:] = [map_api.lanes.polygon[route.lane_row(c)] for c in red_ids]
    R = len(red_ids)
    tokens = np.asarray([str(t) for t in scene.ann_track[rows]] + [f"{RED_LIGHT_TOKEN}_{c}" for c in red_ids], dtype=object)
    polygons = np.concatenate([object_polygons, np.broadcast_to(red_polygons, (M, R))], axis=1)  # (M, A + R)
    trees = tuple(shapely.STRtree(polygons[m], node_capacity=10) for m in range(M))
    is_red = np.concatenate([np.zeros(A, bool), np.ones(R, bool)])

    footprint = shapely.polygons(ego_corners(ego.rear_axle))
    hit = trees[0].query(footprint, predicate="intersects")
    collided = np.zeros(A + R, dtype=bool)
    collided[hit] = ~is_red[hit] | shapely.within(footprint, polygons[0, hit])

    heading = np.concatenate([pose[:, 2], np.zeros(R)])
    observation = _scorer_view(scene, rows, pose, dxy, speed, red_ids, red_polygons, moved)
    return ClosedObservation(
        tokens=tokens, polygons=polygons, centroids=shapely.get_coordinates(shapely.centroid(polygons)).reshape(M, A + R, 2),
        trees=trees, is_red_light=is_red, is_agent=np.concatenate([agent, np.zeros(R, bool)]), heading=heading,
        speed=np.concatenate([speed, np.zeros(R)]), collided=collided, observation=observation,
    )


def _scorer_view(scene: SceneInputs, rows, pose, dxy, speed, red_ids, red_polygons, moved) -> Observation:
    """The forecast as an ``Observation`` at 10 Hz indices 0 … 51, index i holding map i // 2."""
    T = NUM_SAMPLES + SAMPLE_RES
    delta_t = (np.arange(T) // SAMPLE_RES * SAMPLE_RES).astype(np.float64) * STEP_S  # (T,)
    n = len(rows)
    return Observation(
        tokens=np.asarray([str(t) for t in scene.ann_track[rows]], dtype=object),
        present=np.ones((T, n), dtype=bool),
        x=pose[None, :, 0] + delta_t[:, None] * dxy[None, :, 0],
        y=pose[None, :, 1] + delta_t[:, None] * dxy[None, :, 1],
        heading=np.broadcast_to(pose[:, 2], (T, n)).copy(),
        length=scene.ann_size[rows, 0].copy(),
        width=scene.ann_size[rows, 1].copy(),
        is_agent=scene.ann_is_agent[rows].copy(),
        category=np.asarray(scene.ann_category[rows], dtype=object),
        unique_heading=pose[:, 2].copy(),
        unique_speed=speed.copy(),
        red_light_tokens=np.asarray([f"{RED_LIGHT_TOKEN}_{c}" for c in red_ids], dtype=object),
        red_light_polygons=red_polygons,
        red_light_present=np.ones((T, len(red_ids)), dtype=bool),
        polygon_corners=moved[np.arange(T) // SAMPLE_RES],
    )
