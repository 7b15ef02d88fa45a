"""Metric cache records ↔ the ``metric_cache_v1`` / ``metric_cache_v2`` tables (one row per scene).

Geometry is WKB, arrays nested lists; the v2 table is the v1 columns followed by the v2-only ones.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import shapely

from clear_data.pdm.cache.metric_cache import EgoPast, MetricCache
from clear_data.pdm.records import DrivableMap, EgoState, Observation
from clear_data.tables.codecs import nested, object_array

V1_TABLE, V2_TABLE = "metric_cache_v1", "metric_cache_v2"


def _matrix(rows, dtype) -> np.ndarray:
    """list of T lists of A values → (T, A) array (A may be 0)."""
    return np.asarray([np.asarray(r, dtype=dtype) for r in rows], dtype=dtype).reshape(len(rows), -1)


def _wkb(polygons: np.ndarray) -> list[bytes]:
    return shapely.to_wkb(polygons).tolist() if len(polygons) else []


def caches_to_table(caches: list[MetricCache], table: str) -> pa.Table:
    """Rows of ``table`` (``metric_cache_v1`` or ``metric_cache_v2``; without the split partition column)."""
    obs = [c.observation for c in caches]
    f64 = pa.float64()
    out = pa.table(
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
    if table == V2_TABLE:
        for name, column in _v2_columns(caches).items():
            out = out.append_column(name, column)
    return out


def _v2_columns(caches: list[MetricCache]) -> dict[str, pa.Array]:
    """The columns only ``metric_cache_v2`` holds, after the shared ones."""
    f64 = pa.float64()
    humans = [None if c.human_poses is None else np.asarray(c.human_poses).tolist() for c in caches]
    return {
        "scene_type": pa.array([c.scene_type for c in caches], pa.int64()),
        "human_poses": pa.array(humans, pa.list_(pa.list_(f64))),
        "past_time_us": nested(np.stack([c.past.time_us for c in caches]), pa.int64()),
        "past_states": nested(np.stack([c.past.states for c in caches]), f64),
        "log_replay_removed": pa.array([list(c.removed_tokens) for c in caches], pa.list_(pa.string())),
    }


def caches_from_table(table: pa.Table) -> list[MetricCache]:
    """Records of either table; the v2 fields are read when the columns are there."""
    out = []
    v2 = "scene_type" in table.column_names
    for r in table.to_pylist():
        steps = len(r["obs_present"])
        red_tokens = object_array(r["red_light_tokens"])
        observation = Observation(
            tokens=object_array(r["obs_tokens"]),
            present=_matrix(r["obs_present"], bool),
            x=_matrix(r["obs_x"], np.float64),
            y=_matrix(r["obs_y"], np.float64),
            heading=_matrix(r["obs_heading"], np.float64),
            length=np.asarray(r["obs_length"], np.float64),
            width=np.asarray(r["obs_width"], np.float64),
            is_agent=np.asarray(r["obs_is_agent"], bool),
            category=object_array(r["obs_category"]),
            unique_heading=np.asarray(r["obs_unique_heading"], np.float64),
            unique_speed=np.asarray(r["obs_unique_speed"], np.float64),
            red_light_tokens=red_tokens,
            red_light_polygons=object_array(shapely.from_wkb(r["red_light_polygons"])) if red_tokens.size else object_array([]),
            red_light_present=_matrix(r["red_light_present"], bool).reshape(steps, len(red_tokens)),
        )
        drivable = DrivableMap(
            tokens=object_array(r["drivable_tokens"]),
            types=np.asarray(r["drivable_types"], np.int64),
            polygons=object_array(shapely.from_wkb(r["drivable_polygons"])) if r["drivable_polygons"] else object_array([]),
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
                **(_v2_fields(r) if v2 else {}),
            )
        )
    return out


def _v2_fields(r: dict) -> dict:
    return {"scene_type": int(r["scene_type"]),
            "human_poses": None if r["human_poses"] is None else np.asarray(r["human_poses"], np.float64),
            "past": EgoPast(np.asarray(r["past_time_us"], np.int64),
                            np.asarray(r["past_states"], np.float64).reshape(len(r["past_time_us"]), -1)),
            "removed_tokens": tuple(r["log_replay_removed"])}
