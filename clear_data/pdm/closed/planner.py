"""PDM-Closed, the metric cache's reference planner (spec pdm-score-v1.md §2, §4; v2: epdms-v2.md §6).

One planner call at iteration 0: correct the route, forecast the scene at constant velocity,
pick the starting lane, build the Dijkstra centreline and its ±1 m offsets, unroll 3 × 5 IDM
proposals, simulate and score them with an internal scorer, extend the best to 5 s. The
scorer is a parameter because v2 differs only there (EPDMS terms inside the selection).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import ego_center_pose
from clear_data.maps.api import MapApi
from clear_data.pdm.closed import proposals as prop
from clear_data.pdm.closed.centerline import centerline_lanes, discrete_centerline, starting_lane
from clear_data.pdm.closed.forecast import ClosedObservation, closed_observation
from clear_data.pdm.closed.route import RouteDicts, correct_route, lane_id, load_route
from clear_data.pdm.config import PDM_CLOSED_SAMPLING, PdmConfig
from clear_data.pdm.records import DrivableMap, EgoState, SceneInputs
from clear_data.pdm.scoring.batch import ScoringContext
from clear_data.pdm.simulation.simulator import simulate
from clear_data.pdm.spatial.drivable import DrivableIndex, index_drivable_map
from clear_data.pdm.spatial.path import PDMPath

ProposalScorer = Callable[[np.ndarray, ScoringContext], np.ndarray]  # (P, 41, 11) simulated, context → (P,) scores


@dataclass(frozen=True)
class PdmClosedResult:
    """PDM-Closed's output and the route pieces the metric cache stores with it."""

    poses: np.ndarray  # (51, 3) rear-axle x, y, heading (unsimulated IDM poses)
    time_us: np.ndarray  # (51,) int64, t0 + k·100 000
    centerline: np.ndarray  # (K, 3) discrete centreline path (x, y, raw heading)
    route_lane_ids: list[str]  # keys of the corrected route-lane dict
    route_roadblock_ids: list[str]  # corrected route
    original_route_lane_ids: list[str]  # lanes of the uncorrected route (v2 GT red lights)
    starting_lane_id: str
    proposal_index: int  # argmax of proposal_scores (5·path + policy; paths centre, −1 m, +1 m)
    proposal_scores: np.ndarray  # (15,)
    proposal_poses: np.ndarray  # (15, 41, 3) the unrolled proposals the scorer saw (before simulation)


def pdm_closed_trajectory(scene: SceneInputs, map_api: MapApi, drivable: DrivableMap, config: PdmConfig,
                          scorer: ProposalScorer, drivable_index: DrivableIndex | None = None) -> PdmClosedResult:
    """The metric cache's PDM-Closed trajectory.

    ``drivable`` is the map built around the initial ego centre (the cache stores the same one);
    pass its ``drivable_index`` when the caller has built it anyway (its classified tiles are
    reused). ``scorer`` is the metric version's ranking rule (``MetricVersion.proposal_scorer``).
    """
    ego = scene.ego_state(0)
    original = load_route(map_api, scene.route)
    route = load_route(map_api, correct_route(map_api, original, ego.rear_axle))
    observation = closed_observation(scene, map_api, route, config.idm.map_radius_m)
    if drivable_index is None:
        drivable_index = index_drivable_map(drivable, ego_center_pose(ego.rear_axle)[:2])
    return plan(ego, map_api, route, observation, drivable, drivable_index, config, scorer, original)


def plan(ego: EgoState, map_api: MapApi, route: RouteDicts, observation: ClosedObservation, drivable: DrivableMap,
         drivable_index: DrivableIndex, config: PdmConfig, scorer: ProposalScorer,
         original: RouteDicts | None = None) -> PdmClosedResult:
    """Everything after the route correction and the forecast (``_get_closed_loop_trajectory``)."""
    idm = config.idm
    proposal_steps = config.proposal_sampling.num_poses
    total_steps = PDM_CLOSED_SAMPLING.num_poses
    start = starting_lane(map_api, route, drivable, ego.rear_axle)
    centerline_poses = discrete_centerline(map_api, centerline_lanes(map_api, route, start))
    centerline = PDMPath.from_poses(centerline_poses)
    batch = prop.PathBatch.of([centerline] + [centerline.parallel(o) for o in idm.lateral_offsets_m])
    limit = map_api.lanes.speed_limit[start]
    targets = prop.target_velocities(None if np.isnan(limit) else float(limit), idm)
    s0 = prop.initial_progress(batch, ego.rear_axle)
    search = prop.leader_search(batch, s0, float(np.max(targets)), observation, total_steps, total_steps)
    rollout = prop.unroll(batch, s0, float(ego.velocity[0]), targets, observation, search, idm, proposal_steps, total_steps)

    proposals = rollout.poses[:, : proposal_steps + 1]  # (15, 41, 3)
    simulated = simulate(proposals, ego, config.proposal_sampling)  # (15, 41, 11)
    context = ScoringContext(observation.observation, drivable_index, centerline, route.lane_ids, observation.collided_tokens)
    scores = np.asarray(scorer(simulated, context), dtype=np.float64)
    if scores.shape != (len(proposals),):
        raise ShapeError(f"PDM-Closed scorer returned shape {scores.shape}, expected ({len(proposals)},)")
    best = int(np.argmax(scores))
    final = prop.extend(rollout, best, batch, targets, observation, search, idm, proposal_steps, total_steps)
    step_us = int(PDM_CLOSED_SAMPLING.interval_s * 1e6)
    return PdmClosedResult(
        poses=final.poses[best].copy(),
        time_us=ego.time_us + step_us * np.arange(total_steps + 1, dtype=np.int64),
        centerline=centerline_poses,
        route_lane_ids=list(route.lane_ids),
        route_roadblock_ids=list(route.roadblock_ids),
        original_route_lane_ids=list((original or route).lane_ids),
        starting_lane_id=lane_id(map_api, start),
        proposal_index=best,
        proposal_scores=scores,
        proposal_poses=proposals.copy(),
    )
