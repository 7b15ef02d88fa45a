"""Metric cache: everything per scene that scoring needs, as a typed record and a declared table row.

NAVSIM pickles one lzma file per scene; here a log's scenes form one parquet shard
(``metric_cache_v1``), geometry as WKB and arrays as nested lists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import shapely

from clear_data.geometry import ego_center_pose
from clear_data.maps.api import MapApi
from clear_data.navsim.records import nested
from clear_data.pdm.config import NAVSIM_V1, PdmConfig
from clear_data.pdm.spatial.drivable import DrivableIndex, build_drivable_map, index_drivable_map
from clear_data.pdm.cache.inputs import SceneInputs
from clear_data.pdm.cache.observation import gt_observation
from clear_data.pdm.closed.planner import pdm_closed_trajectory
from clear_data.pdm.records import DrivableMap, EgoState, Observation


@dataclass(frozen=True)
class MetricCache:
    scene_token: str
    log_name: str
    map_location: str
    ego: EgoState
    pdm_closed_poses: np.ndarray  # (51, 3) rear-axle x, y, heading at t0 + k·0.1 s (unsimulated IDM poses)
    pdm_closed_time_us: np.ndarray  # (51,) int64
    centerline: np.ndarray  # (K, 3) PDM-Closed centreline discrete path (x, y, heading)
    route_lane_ids: tuple[str, ...]  # lanes and connectors of the corrected route
    route_roadblock_ids: tuple[str, ...]  # corrected route
    drivable: DrivableMap
    observation: Observation  # ground truth at 0.1 s, 51 steps (v1)


def _obj(values) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


def _matrix(rows, dtype) -> np.ndarray:
    """list of T lists of A values → (T, A) array (A may be 0)."""
    return np.asarray([np.asarray(r, dtype=dtype) for r in rows], dtype=dtype).reshape(len(rows), -1)


def _wkb(polygons: np.ndarray) -> list[bytes]:
    return shapely.to_wkb(polygons).tolist() if len(polygons) else []


def caches_to_table(caches: list[MetricCache]) -> pa.Table:
    """Rows of ``metric_cache_v1`` (without the split partition column)."""
    obs = [c.observation for c in caches]
    f64 = pa.float64()
    return pa.table(
        {
            "scene_token": pa.array([c.scene_token for c in caches], pa.string()),
            "log_name": pa.array([c.log_name for c in caches], pa.string()),
            "map_location": pa.array([c.map_location for c in caches], pa.string()),
            "time_us": pa.array([c.ego.time_us for c in caches], pa.int64()),
            "ego_rear_axle": nested(np.stack([c.ego.rear_axle for c in caches]), f64),
            "ego_velocity": nested(np.stack([c.ego.velocity for c in caches]), f64),
            "ego_acceleration": nested(np.stack([c.ego.acceleration for c in caches]), f64),
            "pdm_closed_poses": nested(np.stack([c.pdm_closed_poses for c in caches]), f64),
            "pdm_closed_time_us": nested(np.stack([c.pdm_closed_time_us for c in caches]), pa.int64()),
            "centerline": pa.array([c.centerline.tolist() for c in caches], pa.list_(pa.list_(f64))),
            "route_lane_ids": pa.array([list(c.route_lane_ids) for c in caches], pa.list_(pa.string())),
            "route_roadblock_ids": pa.array([list(c.route_roadblock_ids) for c in caches], pa.list_(pa.string())),
            "drivable_tokens": pa.array([c.drivable.tokens.tolist() for c in caches], pa.list_(pa.string())),
            "drivable_types": pa.array([np.asarray(c.drivable.types, np.int64).tolist() for c in caches], pa.list_(pa.int64())),
            "drivable_polygons": pa.array([_wkb(c.drivable.polygons) for c in caches], pa.list_(pa.binary())),
            "obs_tokens": pa.array([o.tokens.tolist() for o in obs], pa.list_(pa.string())),
            "obs_category": pa.array([o.category.tolist() for o in obs], pa.list_(pa.string())),
            "obs_is_agent": pa.array([np.asarray(o.is_agent, bool).tolist() for o in obs], pa.list_(pa.bool_())),
            "obs_length": pa.array([o.length.tolist() for o in obs], pa.list_(f64)),
            "obs_width": pa.array([o.width.tolist() for o in obs], pa.list_(f64)),
            "obs_unique_heading": pa.array([o.unique_heading.tolist() for o in obs], pa.list_(f64)),
            "obs_unique_speed": pa.array([o.unique_speed.tolist() for o in obs], pa.list_(f64)),
            "obs_present": pa.array([o.present.tolist() for o in obs], pa.list_(pa.list_(pa.bool_()))),
            "obs_x": pa.array([o.x.tolist() for o in obs], pa.list_(pa.list_(f64))),
            "obs_y": pa.array([o.y.tolist() for o in obs], pa.list_(pa.list_(f64))),
            "obs_heading": pa.array([o.heading.tolist() for o in obs], pa.list_(pa.list_(f64))),
            "red_light_tokens": pa.array([o.red_light_tokens.tolist() for o in obs], pa.list_(pa.string())),
            "red_light_polygons": pa.array([_wkb(o.red_light_polygons) for o in obs], pa.list_(pa.binary())),
            "red_light_present": pa.array([o.red_light_present.tolist() for o in obs], pa.list_(pa.list_(pa.bool_()))),
        }
    )


def caches_from_table(table: pa.Table) -> list[MetricCache]:
    out = []
    for r in table.to_pylist():
        steps = len(r["obs_present"])
        red_tokens = _obj(r["red_light_tokens"])
        observation = Observation(
            tokens=_obj(r["obs_tokens"]),
            present=_matrix(r["obs_present"], bool),
            x=_matrix(r["obs_x"], np.float64),
            y=_matrix(r["obs_y"], np.float64),
            heading=_matrix(r["obs_heading"], np.float64),
            length=np.asarray(r["obs_length"], np.float64),
            width=np.asarray(r["obs_width"], np.float64),
            is_agent=np.asarray(r["obs_is_agent"], bool),
            category=_obj(r["obs_category"]),
            unique_heading=np.asarray(r["obs_unique_heading"], np.float64),
            unique_speed=np.asarray(r["obs_unique_speed"], np.float64),
            red_light_tokens=red_tokens,
            red_light_polygons=_obj(shapely.from_wkb(r["red_light_polygons"])) if red_tokens.size else _obj([]),
            red_light_present=_matrix(r["red_light_present"], bool).reshape(steps, len(red_tokens)),
        )
        drivable = DrivableMap(
            tokens=_obj(r["drivable_tokens"]),
            types=np.asarray(r["drivable_types"], np.int64),
            polygons=_obj(shapely.from_wkb(r["drivable_polygons"])) if r["drivable_polygons"] else _obj([]),
        )
        out.append(
            MetricCache(
                scene_token=r["scene_token"],
                log_name=r["log_name"],
                map_location=r["map_location"],
                ego=EgoState(np.asarray(r["ego_rear_axle"]), np.asarray(r["ego_velocity"]), np.asarray(r["ego_acceleration"]), r["time_us"]),
                pdm_closed_poses=np.asarray(r["pdm_closed_poses"], np.float64),
                pdm_closed_time_us=np.asarray(r["pdm_closed_time_us"], np.int64),
                centerline=np.asarray(r["centerline"], np.float64).reshape(-1, 3),
                route_lane_ids=tuple(r["route_lane_ids"]),
                route_roadblock_ids=tuple(r["route_roadblock_ids"]),
                drivable=drivable,
                observation=observation,
            )
        )
    return out


def build_metric_cache(scene: SceneInputs, map_api: MapApi, config: PdmConfig = NAVSIM_V1,
                       observation: Observation | None = None) -> tuple[MetricCache, DrivableIndex]:
    """The v1 metric cache of one scene (MetricCacheProcessor), and the drivable index it built on the way.

    ``observation``: what proposals are scored against; default v1's ground-truth boxes over the horizon.
    """
    ego = scene.ego_state(0)
    center = ego_center_pose(ego.rear_axle)[:2]
    drivable = build_drivable_map(map_api, center, config.idm.map_radius_m)
    index = index_drivable_map(drivable, center)
    closed = pdm_closed_trajectory(scene, map_api, drivable, config, drivable_index=index)
    cache = MetricCache(
        scene_token=scene.token,
        log_name=scene.log_name,
        map_location=scene.map_location,
        ego=ego,
        pdm_closed_poses=closed.poses,
        pdm_closed_time_us=closed.time_us,
        centerline=closed.centerline,
        route_lane_ids=tuple(closed.route_lane_ids),
        route_roadblock_ids=tuple(closed.route_roadblock_ids),
        drivable=drivable,
        observation=observation if observation is not None else gt_observation(scene, config.observation_horizon_steps),
    )
    return cache, index
