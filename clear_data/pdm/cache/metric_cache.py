"""Metric cache: everything per scene that scoring needs, as one typed record for both NAVSIM versions.

NAVSIM pickles one lzma file per scene; here a log's scenes form one parquet shard
(``metric_cache_v1`` / ``metric_cache_v2``, codec in ``table``). The v2 cache holds the same
fields with v2 content (``metric_cache_v2`` explains the differences) plus what only v2 scoring
reads: the scene type and human trajectory (penalty filter), the logged past (history comfort)
and the tracks log replay removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import SceneError, ShapeError
from clear_data.geometry import ego_center_pose
from clear_data.maps.api import MapApi
from clear_data.pdm.cache.observation import gt_observation
from clear_data.pdm.closed.planner import ProposalScorer, pdm_closed_trajectory
from clear_data.pdm.config import STATE_SIZE, PdmConfig
from clear_data.pdm.records import DrivableMap, EgoState, Observation, SceneInputs
from clear_data.pdm.spatial.drivable import DrivableIndex, build_drivable_map, index_drivable_map

ORIGINAL, SYNTHETIC = 0, 1  # navsim SceneFrameType


@dataclass(frozen=True)
class EgoPast:
    """The logged ego at t0 − 1.5 s … t0 (v2 history comfort)."""

    time_us: np.ndarray  # (K,) int64
    states: np.ndarray  # (K, 11) state arrays (steering and angular terms 0)

    def __post_init__(self) -> None:
        time_us = np.asarray(self.time_us, dtype=np.int64)
        states = np.asarray(self.states, dtype=np.float64)
        if time_us.ndim != 1 or len(time_us) < 2 or states.shape != (len(time_us), STATE_SIZE):
            raise ShapeError(f"EgoPast: states {states.shape} at {time_us.shape} times, need (K ≥ 2, {STATE_SIZE})")
        object.__setattr__(self, "time_us", time_us)
        object.__setattr__(self, "states", states)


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
    observation: Observation  # ground truth at 0.1 s: v1 51 steps; v2 41 with route red lights, log replay applied
    # v2 only (None / () in a v1 cache):
    scene_type: int = ORIGINAL
    human_poses: np.ndarray | None = None  # (8, 3) logged future, ego frame at 0.5 … 4 s; None if synthetic or v1
    past: EgoPast | None = None
    removed_tokens: tuple[str, ...] = ()  # objects the log-replay policy dropped (box touching the ego at t0)

    def __post_init__(self) -> None:
        if self.scene_type not in (ORIGINAL, SYNTHETIC):
            raise SceneError(self.scene_token, f"scene_type must be {ORIGINAL} or {SYNTHETIC}, got {self.scene_type!r}")
        if self.human_poses is not None:
            human = np.asarray(self.human_poses, dtype=np.float64)
            if human.shape != (8, 3) or not np.isfinite(human).all():
                raise ShapeError(f"MetricCache.human_poses: expected finite (8, 3), got {human.shape}")
            object.__setattr__(self, "human_poses", human)


def build_metric_cache(scene: SceneInputs, map_api: MapApi, config: PdmConfig, proposal_scorer: ProposalScorer,
                       observation: Observation | None = None) -> tuple[MetricCache, DrivableIndex]:
    """The v1 metric cache of one scene (MetricCacheProcessor), and the drivable index it built on the way.

    ``proposal_scorer``: the version's rule PDM-Closed ranks its proposals by. ``observation``:
    what proposals are scored against; default v1's ground-truth boxes over the horizon.
    """
    ego = scene.ego_state(0)
    center = ego_center_pose(ego.rear_axle)[:2]
    drivable = build_drivable_map(map_api, center, config.idm.map_radius_m)
    index = index_drivable_map(drivable, center)
    closed = pdm_closed_trajectory(scene, map_api, drivable, config, proposal_scorer, drivable_index=index)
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
