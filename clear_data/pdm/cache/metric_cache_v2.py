"""NAVSIM v2 metric cache (epdms-v2.md §2, §3): what one-stage EPDMS scoring needs per scene.

Beside the v1 layout (``MetricCache``, here with v2 content) it holds the human trajectory for
the penalty filter, the logged past for history comfort and the scene type. Differences from
v1 in the shared fields: the GT observation has 41 maps (0 … 4 s) with the red lights of the
*uncorrected* route at 10 Hz (zero-order hold of iterations 0 … 8), the PDM-Closed reference
is chosen by the v2 scorer, and the log-replay policy's removal of every object whose box
touches the initial ego footprint is already applied (the removed tokens are kept).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pyarrow as pa
import shapely

from clear_data.errors import SceneError, ShapeError
from clear_data.geometry import box_corners, ego_corners
from clear_data.maps.api import MapApi
from clear_data.navsim.records import nested
from clear_data.pdm.config import NAVSIM_V2, STATE_SIZE, PdmConfig
from clear_data.pdm.spatial.drivable import DrivableIndex
from clear_data.pdm.cache.inputs import SceneInputs
from clear_data.pdm.cache.metric_cache import MetricCache, build_metric_cache, caches_from_table, caches_to_table
from clear_data.pdm.cache.observation import gt_observation, red_lights_from_status
from clear_data.pdm.records import EgoState, Observation
from clear_data.pdm.closed.route import load_route
from clear_data.pdm.simulation.trajectory import ego_state_array

ORIGINAL, SYNTHETIC = 0, 1  # navsim SceneFrameType
SYNTHETIC_TOKEN_LENGTH = 17  # metric_cache_processor: "TODO: we should infer this from the scene metadata"
PAST_ITERATIONS = (-3, -2, -1, 0)  # get_ego_past_trajectory(0, 1.5): t0 − 1.5 s … t0
STATUS_STEP_S = 0.5  # traffic-light status rate of the logs


@dataclass(frozen=True)
class MetricCacheV2:
    """One scene's v2 metric cache; ``core`` has the v1 fields with v2 content (see the module doc)."""

    core: MetricCache  # observation: 41 maps, route red lights, log replay applied; PDM-Closed v2
    scene_type: int  # ORIGINAL or SYNTHETIC
    human_poses: np.ndarray | None  # (8, 3) logged future, ego rear-axle frame at 0.5 … 4 s; None if synthetic
    past_time_us: np.ndarray  # (4,) int64 frames t0 − 1.5 s … t0
    past_states: np.ndarray  # (4, 11) logged ego state arrays at those frames (steering and angular terms 0)
    removed_tokens: tuple[str, ...]  # objects the log-replay policy dropped (box touching the ego at t0)

    def __post_init__(self) -> None:
        if self.scene_type not in (ORIGINAL, SYNTHETIC):
            raise SceneError(self.core.scene_token, f"scene_type must be {ORIGINAL} or {SYNTHETIC}, got {self.scene_type!r}")
        if self.human_poses is not None:
            human = np.asarray(self.human_poses, dtype=np.float64)
            if human.shape != (8, 3) or not np.isfinite(human).all():
                raise ShapeError(f"MetricCacheV2.human_poses: expected finite (8, 3), got {human.shape}")
            object.__setattr__(self, "human_poses", human)
        past_time = np.asarray(self.past_time_us, dtype=np.int64)
        past = np.asarray(self.past_states, dtype=np.float64)
        if past_time.ndim != 1 or len(past_time) < 2 or past.shape != (len(past_time), STATE_SIZE):
            raise ShapeError(f"MetricCacheV2: past states {past.shape} at {past_time.shape} times, need (K ≥ 2, {STATE_SIZE})")
        object.__setattr__(self, "past_time_us", past_time)
        object.__setattr__(self, "past_states", past)

    @property
    def scene_token(self) -> str:
        return self.core.scene_token

    @property
    def ego(self) -> EgoState:
        return self.core.ego

    @property
    def observation(self) -> Observation:
        return self.core.observation


def scene_type(token: str) -> int:
    return SYNTHETIC if len(token) == SYNTHETIC_TOKEN_LENGTH else ORIGINAL


def human_trajectory(scene: SceneInputs, num_poses: int = 8) -> np.ndarray:
    """nuPlan ``absolute_to_relative_poses`` of the ego at iterations 0 … num_poses, first dropped.  → (num_poses, 3)

    Pose = (T[0, 2], T[1, 2], atan2(T[1, 0], T[0, 0])) of inv(T₀) @ Tᵢ, with 3×3 homogeneous
    matrices as nuPlan builds them (the float results follow that route, not a rotation).
    """
    frames = [scene.iteration(i) for i in range(num_poses + 1)]
    if frames[-1] >= len(scene.frame_tokens):
        raise SceneError(scene.token, f"human trajectory needs iteration {num_poses}, the scene has "
                                      f"{len(scene.frame_tokens) - scene.num_history_frames} future frames")
    pose = scene.ego_pose[frames]  # (P + 1, 3)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    matrices = np.zeros((len(frames), 3, 3))
    matrices[:, 0, 0], matrices[:, 0, 1], matrices[:, 0, 2] = c, -s, pose[:, 0]
    matrices[:, 1, 0], matrices[:, 1, 1], matrices[:, 1, 2] = s, c, pose[:, 1]
    matrices[:, 2, 2] = 1.0
    relative = np.linalg.inv(matrices[0]) @ matrices  # (P + 1, 3, 3)
    out = np.stack([relative[:, 0, 2], relative[:, 1, 2], np.arctan2(relative[:, 1, 0], relative[:, 0, 0])], axis=-1)
    return out[1:]


def past_ego(scene: SceneInputs) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps (4,) and state arrays (4, 11) of the logged ego at iterations −3 … 0."""
    if scene.iteration(PAST_ITERATIONS[0]) < 0:
        raise SceneError(scene.token, f"history comfort needs 4 history frames, the scene has {scene.num_history_frames}")
    time_us = np.array([scene.timestamp_us[scene.iteration(i)] for i in PAST_ITERATIONS], dtype=np.int64)
    return time_us, np.stack([ego_state_array(scene.ego_state(i)) for i in PAST_ITERATIONS])


def route_red_lights(scene: SceneInputs, map_api: MapApi, horizon_steps: int, interval_s: float = 0.1):
    """Red lights on the lanes of the logged (uncorrected) route, status of iteration ⌊t / 5⌋ at step t."""
    route = load_route(map_api, scene.route)
    polygons = {lane: map_api.lanes.polygon[route.lane_row(lane)] for lane in route.lane_ids}
    hold = int(round(STATUS_STEP_S / interval_s))
    iterations = range(horizon_steps // hold + 1)
    if scene.iteration(iterations[-1]) >= len(scene.frame_tokens):
        raise SceneError(scene.token, f"red lights need iteration {iterations[-1]}")
    statuses = [scene.traffic_lights[scene.iteration(i)] for i in iterations]
    return red_lights_from_status(statuses, polygons, horizon_steps + 1, hold)


def remove_initial_overlaps(observation: Observation, ego_rear_axle: np.ndarray) -> tuple[Observation, tuple[str, ...]]:
    """``LogReplayTrafficAgents``: drop, from every map, each object whose t = 0 box touches the ego footprint.

    Statics count as well; an object absent at t = 0 is kept. The remaining objects keep their
    first-appearance data, so only columns are removed.
    """
    present = np.flatnonzero(observation.present[0])  # (A0,)
    centers = np.stack([observation.x[0, present], observation.y[0, present], observation.heading[0, present]], axis=-1)
    corners = box_corners(centers, observation.length[present] / 2.0, observation.width[present] / 2.0)  # (A0, 4, 2)
    ego = shapely.polygons(ego_corners(np.asarray(ego_rear_axle, dtype=np.float64)))
    touching = present[shapely.intersects(shapely.polygons(corners), ego)] if len(present) else present
    if not len(touching):
        return observation, ()
    keep = np.ones(len(observation.tokens), dtype=bool)
    keep[touching] = False
    columns = {name: getattr(observation, name)[:, keep] for name in ("present", "x", "y", "heading")}
    columns |= {name: getattr(observation, name)[keep] for name in
                ("tokens", "length", "width", "is_agent", "category", "unique_heading", "unique_speed")}
    return replace(observation, **columns), tuple(str(t) for t in observation.tokens[touching])


def build_metric_cache_v2(scene: SceneInputs, map_api: MapApi, config: PdmConfig = NAVSIM_V2) -> tuple[MetricCacheV2, DrivableIndex]:
    """The v2 metric cache of one scene (``MetricCacheProcessor.compute_metric_cache``), and its drivable index."""
    horizon = config.proposal_sampling.num_poses  # 40: maps at 0 … 4 s
    red_lights = route_red_lights(scene, map_api, horizon, config.proposal_sampling.interval_s)
    observation, removed = remove_initial_overlaps(gt_observation(scene, horizon, red_lights), scene.ego_state(0).rear_axle)
    core, index = build_metric_cache(scene, map_api, config, observation)
    kind = scene_type(scene.token)
    past_time_us, past_states = past_ego(scene)
    human = human_trajectory(scene) if kind == ORIGINAL else None
    return MetricCacheV2(core, kind, human, past_time_us, past_states, removed), index


def caches_v2_to_table(caches: list[MetricCacheV2]) -> pa.Table:
    """Rows of ``metric_cache_v2`` (without the split partition column): the v1 columns, then the v2 ones."""
    table = caches_to_table([c.core for c in caches])
    f64 = pa.float64()
    humans = [None if c.human_poses is None else np.asarray(c.human_poses).tolist() for c in caches]
    extra = {
        "scene_type": pa.array([c.scene_type for c in caches], pa.int64()),
        "human_poses": pa.array(humans, pa.list_(pa.list_(f64))),
        "past_time_us": nested(np.stack([c.past_time_us for c in caches]), pa.int64()),
        "past_states": nested(np.stack([c.past_states for c in caches]), f64),
        "log_replay_removed": pa.array([list(c.removed_tokens) for c in caches], pa.list_(pa.string())),
    }
    for name, column in extra.items():
        table = table.append_column(name, column)
    return table


def caches_v2_from_table(table: pa.Table) -> list[MetricCacheV2]:
    cores = caches_from_table(table)
    rows = table.select(["scene_type", "human_poses", "past_time_us", "past_states", "log_replay_removed"]).to_pylist()
    return [
        MetricCacheV2(
            core=core, scene_type=int(r["scene_type"]),
            human_poses=None if r["human_poses"] is None else np.asarray(r["human_poses"], np.float64),
            past_time_us=np.asarray(r["past_time_us"], np.int64),
            past_states=np.asarray(r["past_states"], np.float64).reshape(len(r["past_time_us"]), -1),
            removed_tokens=tuple(r["log_replay_removed"]),
        )
        for core, r in zip(cores, rows)
    ]
