"""NAVSIM v2 metric cache (epdms-v2.md §2, §3): what one-stage EPDMS scoring needs per scene.

The same :class:`MetricCache` record as v1, with its v2-only fields filled: the human trajectory
for the penalty filter, the logged past for history comfort and the scene type. Differences from
v1 in the shared fields: the GT observation has 41 maps (0 … 4 s) with the red lights of the
*uncorrected* route at 10 Hz (zero-order hold of iterations 0 … 8), the PDM-Closed reference
is chosen by the v2 scorer, and the log-replay policy's removal of every object whose box
touches the initial ego footprint is already applied (the removed tokens are kept).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely

from clear_data.errors import SceneError
from clear_data.geometry import box_corners, ego_corners
from clear_data.maps.api import MapApi
from clear_data.pdm.cache.metric_cache import ORIGINAL, SYNTHETIC, EgoPast, MetricCache, build_metric_cache
from clear_data.pdm.cache.observation import gt_observation, red_lights_from_status
from clear_data.pdm.closed.planner import ProposalScorer
from clear_data.pdm.closed.route import load_route
from clear_data.pdm.config import PdmConfig
from clear_data.pdm.records import Observation, SceneInputs
from clear_data.pdm.simulation.trajectory import ego_state_array
from clear_data.pdm.spatial.drivable import DrivableIndex

SYNTHETIC_TOKEN_LENGTH = 17  # metric_cache_processor: "TODO: we should infer this from the scene metadata"
PAST_ITERATIONS = (-3, -2, -1, 0)  # get_ego_past_trajectory(0, 1.5): t0 − 1.5 s … t0
STATUS_STEP_S = 0.5  # traffic-light status rate of the logs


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


def past_ego(scene: SceneInputs) -> EgoPast:
    """The logged ego at iterations −3 … 0: timestamps (4,) and state arrays (4, 11)."""
    if scene.iteration(PAST_ITERATIONS[0]) < 0:
        raise SceneError(scene.token, f"history comfort needs 4 history frames, the scene has {scene.num_history_frames}")
    time_us = np.array([scene.timestamp_us[scene.iteration(i)] for i in PAST_ITERATIONS], dtype=np.int64)
    return EgoPast(time_us, np.stack([ego_state_array(scene.ego_state(i)) for i in PAST_ITERATIONS]))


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


def build_metric_cache_v2(scene: SceneInputs, map_api: MapApi, config: PdmConfig,
                          proposal_scorer: ProposalScorer) -> tuple[MetricCache, DrivableIndex]:
    """The v2 metric cache of one scene (``MetricCacheProcessor.compute_metric_cache``), and its drivable index."""
    horizon = config.proposal_sampling.num_poses  # 40: maps at 0 … 4 s
    red_lights = route_red_lights(scene, map_api, horizon, config.proposal_sampling.interval_s)
    observation, removed = remove_initial_overlaps(gt_observation(scene, horizon, red_lights), scene.ego_state(0).rear_axle)
    core, index = build_metric_cache(scene, map_api, config, proposal_scorer, observation)
    kind = scene_type(scene.token)
    human = human_trajectory(scene) if kind == ORIGINAL else None
    return replace(core, scene_type=kind, human_poses=human, past=past_ego(scene), removed_tokens=removed), index
