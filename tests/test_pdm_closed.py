"""PDM-Closed: route correction, starting lane, centreline, IDM proposals and selection.

Conformance: the 14 set_a scenes (pdm_closed.parquet / pdm_closed_v2.parquet). Rules: tiny
hand-built worlds (a block graph for the BFS quirks, a straight two-block road for the IDM).
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from clear_data.geometry import ego_center_pose
from clear_data.maps.api import LANE, LANE_CONNECTOR, ROADBLOCK, ROADBLOCK_CONNECTOR, BlockGraph, LaneGraph, MapApi
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.closed import proposals as prop
from clear_data.pdm.closed.centerline import centerline_lanes, discrete_centerline, starting_lane
from clear_data.pdm.closed.forecast import closed_observation
from clear_data.pdm.closed.planner import pdm_closed_trajectory
from clear_data.pdm.closed.route import bfs_roadblocks, correct_route, load_route
from clear_data.pdm.config import NAVSIM_V1
from clear_data.pdm.records import SceneInputs
from clear_data.pdm.spatial.drivable import build_drivable_map
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.versions import EPDMS, PDMS

# ----------------------------------------------------------------------------- conformance


@pytest.fixture(scope="module")
def closed_set(set_a, set_a_dataset):
    from clear_data.maps.api import load_map_api

    expected = {r["scene_token"]: r for r in pq.read_table(set_a / "pdm_closed.parquet").to_pylist()}
    expected_v2 = {r["scene_token"]: r for r in pq.read_table(set_a / "pdm_closed_v2.parquet").to_pylist()}
    logs = sorted({r["log_name"] for r in expected.values()})
    scenes = [s for log in logs for s in log_scene_inputs(set_a_dataset, "synthetic", log, set(expected))]
    maps = {loc: load_map_api(set_a_dataset, loc) for loc in {s.map_location for s in scenes}}
    return scenes, maps, expected, expected_v2


def _route_and_centerline(scene, map_api):
    ego = scene.ego_state(0)
    route = load_route(map_api, correct_route(map_api, load_route(map_api, scene.route), ego.rear_axle))
    drivable = build_drivable_map(map_api, ego_center_pose(ego.rear_axle)[:2])
    start = starting_lane(map_api, route, drivable, ego.rear_axle)
    return route, drivable, start, discrete_centerline(map_api, centerline_lanes(map_api, route, start))


def test_route_lanes_and_centerline_match_official(closed_set):
    scenes, maps, expected, _ = closed_set
    assert len(scenes) == 14
    for scene in scenes:
        route, _, _, centerline = _route_and_centerline(scene, maps[scene.map_location])
        want = expected[scene.token]
        assert list(route.lane_ids) == want["route_lane_ids"], scene.token
        ref = np.asarray(want["centerline"])
        assert centerline.shape == ref.shape, scene.token
        assert np.abs(centerline - ref).max() <= 1e-9, scene.token  # headings: ≤ 1 ulp (numpy 2 arctan2)


def _rollouts(scene, map_api, route, drivable, start, centerline):
    ego = scene.ego_state(0)
    observation = closed_observation(scene, map_api, route)
    path = PDMPath.from_poses(centerline)
    batch = prop.PathBatch.of([path, path.parallel(-1.0), path.parallel(1.0)])
    targets = prop.target_velocities(float(map_api.lanes.speed_limit[start]), NAVSIM_V1.idm)
    s0 = prop.initial_progress(batch, ego.rear_axle)
    search = prop.leader_search(batch, s0, float(targets.max()), observation, 50, 50)
    rollout = prop.unroll(batch, s0, float(ego.velocity[0]), targets, observation, search, NAVSIM_V1.idm, 40, 50)
    return np.stack([prop.extend(rollout, q, batch, targets, observation, search, NAVSIM_V1.idm, 40, 50).poses[q] for q in range(15)])


def test_official_trajectory_is_one_of_the_unrolled_proposals(closed_set):
    """IDM, leader search and extension, independent of the scorer: v1 and v2 pick among the same 15."""
    scenes, maps, expected, expected_v2 = closed_set
    for scene in scenes:
        map_api = maps[scene.map_location]
        extended = _rollouts(scene, map_api, *_route_and_centerline(scene, map_api))  # (15, 51, 3)
        for table in (expected, expected_v2):
            error = np.abs(extended - np.asarray(table[scene.token]["pdm_closed_rear_axle"])[None]).max(axis=(1, 2))
            assert error.min() <= 1e-9, (scene.token, error.min())


@pytest.mark.parametrize("version", [PDMS, EPDMS], ids=["v1", "v2"])
def test_pdm_closed_trajectory_matches_official(closed_set, version):
    scenes, maps, expected, expected_v2 = closed_set
    table = expected if version is PDMS else expected_v2
    for scene in scenes:
        map_api = maps[scene.map_location]
        ego = scene.ego_state(0)
        drivable = build_drivable_map(map_api, ego_center_pose(ego.rear_axle)[:2])
        result = pdm_closed_trajectory(scene, map_api, drivable, version.config, version.proposal_scorer)
        want = table[scene.token]
        assert np.array_equal(result.time_us, want["pdm_closed_time_us"]), scene.token
        assert np.abs(result.poses - np.asarray(want["pdm_closed_rear_axle"])).max() <= 1e-9, (scene.token, result.proposal_index)
        assert result.route_lane_ids == want["route_lane_ids"]


# ----------------------------------------------------------------------------- hand-built worlds


def _obj(values) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


def _ints(lists) -> list[np.ndarray]:
    return [np.asarray(v, dtype=np.int64) for v in lists]


def _block_map(block_ids, outgoing) -> MapApi:
    """Roadblocks only (no lanes): enough for the BFS. outgoing: {row: [rows]}."""
    n = len(block_ids)
    out = [outgoing.get(i, []) for i in range(n)]
    inc = [[j for j in range(n) if i in out[j]] for i in range(n)]
    polys = _obj([shapely.box(i * 10, 0, i * 10 + 5, 5) for i in range(n)])
    lanes = LaneGraph(np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros(0, np.int64), _obj([]), _obj([]), np.zeros(0),
                      [], [], np.zeros(0, bool))
    blocks = BlockGraph(np.asarray(block_ids, np.int64), np.zeros(n, np.int8), polys, _ints([[]] * n), _ints(inc), _ints(out),
                        shapely.STRtree(polys))
    return MapApi("toy", lanes, blocks, np.zeros(0, np.int64), _obj([]), np.zeros(0, np.int64), _obj([]))


def test_bfs_keeps_the_last_parent_per_level_and_no_visited_set():
    # S → A, B;  A → C, D;  B → C;  C → T;  D → T.  Level 3 is [C, D, C]: the last C (from B) is
    # the one whose T is written last, so the official path is S B C T, not S A C T (a visited
    # set) nor S A D T (levels deduplicated by first occurrence).
    S, A, B, C, D, T = range(6)
    api = _block_map([10, 11, 12, 13, 14, 15], {S: [A, B], A: [C, D], B: [C], C: [T], D: [T]})
    assert bfs_roadblocks(api, S, ["15"], max_depth=30, forward=True) == [S, B, C, T]
    assert bfs_roadblocks(api, S, ["15"], max_depth=3, forward=True) is None  # T sits at depth 4
    # backward from T: level 3 is [A, B, A], S's parent is the last A, whose parent is D
    assert bfs_roadblocks(api, T, ["10"], max_depth=30, forward=False) == [S, A, D, T]  # driving order
    # two targets on one level: the first in queue order wins (C before D on level 3)
    assert bfs_roadblocks(api, S, ["14", "13"], max_depth=30, forward=True) == [S, B, C]


def _straight_road(speed_limit=10.0, length=100.0):
    """Blocks 100 (x 0…L) → 200 (connector, L…L+10) → 101 (L+10…2L+10), plus an unconnected block 102 far away;
    lanes 1 (y 0) and 2 (y 3.5) in 100, connector 3 continues lane 1 into lane 4 of 101. Baselines every metre along +x."""
    def lane(x0, x1, y):
        xs = np.arange(x0, x1 + 0.5, 1.0)
        return shapely.box(x0, y - 1.75, x1, y + 1.75), shapely.linestrings(np.column_stack([xs, np.full(len(xs), y)]))

    L = length
    l1, l2, c3, l4 = lane(0, L, 0.0), lane(0, L, 3.5), lane(L, L + 10, 0.0), lane(L + 10, 2 * L + 10, 0.0)
    lanes = LaneGraph(
        ids=np.array([1, 2, 4, 3]), kind=np.array([LANE, LANE, LANE, LANE_CONNECTOR], np.int8), block=np.array([0, 0, 1, 3]),
        polygon=_obj([l1[0], l2[0], l4[0], c3[0]]), baseline=_obj([l1[1], l2[1], l4[1], c3[1]]),
        speed_limit=np.full(4, speed_limit), outgoing=_ints([[3], [], [], [2]]), incoming=_ints([[], [], [3], [0]]),
        has_traffic_light=np.array([False, False, False, True]),
    )
    polys = _obj([shapely.box(0, -1.75, L, 5.25), shapely.box(L + 10, -1.75, 2 * L + 10, 1.75),
                  shapely.box(5000, 5000, 5010, 5010), shapely.box(L, -1.75, L + 10, 1.75)])  # 102: isolated, far away
    blocks = BlockGraph(np.array([100, 101, 102, 200]), np.array([ROADBLOCK, ROADBLOCK, ROADBLOCK, ROADBLOCK_CONNECTOR], np.int8),
                        polys, _ints([[0, 1], [2], [], [3]]), _ints([[], [3], [], [0]]), _ints([[3], [], [], [1]]),
                        shapely.STRtree(polys))
    return MapApi("toy", lanes, blocks, np.zeros(0, np.int64), _obj([]), np.zeros(0, np.int64), _obj([]))


def _scene(ego_x, ego_v, objects=(), red=(), route=("100", "200", "101"), ego_y=0.0) -> SceneInputs:
    """One frame (iteration 0); objects: (track, category, x, y, heading, length, width, vx, vy)."""
    n = len(objects)
    cols = list(zip(*objects)) if n else [[]] * 9
    return SceneInputs(
        token="toy", log_name="toy", map_location="toy", num_history_frames=1, frame_tokens=_obj(["f0"]),
        timestamp_us=np.array([1_000_000]), ego_pose=np.array([[ego_x, ego_y, 0.0]]), ego_velocity=np.array([[ego_v, 0.0]]),
        ego_acceleration=np.zeros((1, 2)), route=list(route), ann_frame=np.zeros(n, np.int64), ann_track=_obj(cols[0]),
        ann_category=_obj(cols[1]), ann_is_agent=np.isin(np.asarray(cols[1], dtype=object), ["vehicle", "pedestrian", "bicycle"]),
        ann_pose=np.column_stack([cols[2], cols[3], cols[4]]).reshape(n, 3).astype(float),
        ann_size=np.column_stack([cols[5], cols[6], np.ones(n)]).reshape(n, 3).astype(float),
        ann_velocity=np.column_stack([cols[7], cols[8]]).reshape(n, 2).astype(float),
        traffic_lights=[[(c, True) for c in red]], future_poses=np.zeros((8, 3)),
    )


def _full_speed(simulated, context):
    """Stub selection: the centreline at the full speed limit (proposal 4)."""
    return -np.abs(np.arange(len(simulated)) - 4.0)


def _run(scene, api):
    ego = scene.ego_state(0)
    return pdm_closed_trajectory(scene, api, build_drivable_map(api, ego_center_pose(ego.rear_axle)[:2]), NAVSIM_V1, _full_speed)


def test_free_road_accelerates_to_the_speed_limit_along_the_centreline():
    api = _straight_road(speed_limit=10.0)
    result = _run(_scene(5.0, 8.0), api)
    assert result.route_lane_ids == ["1", "2", "3", "4"] and result.starting_lane_id == "1"
    assert result.poses.shape == (51, 3) and np.all(result.poses[:, 1] == 0.0)
    assert np.all(np.diff(result.poses[:, 0]) > 0)
    # first step: the zero leader at time index 1 gives a 1 m gap, so the IDM brakes at -3 m/s²
    assert result.poses[1, 0] - result.poses[0, 0] == pytest.approx(0.8)
    assert result.poses[2, 0] - result.poses[1, 0] == pytest.approx(0.1 * (8.0 - 0.3))
    assert np.array_equal(result.time_us, 1_000_000 + 100_000 * np.arange(51))
    # then the IDM's free-road term: speed rises every step towards the 10 m/s limit and never passes it
    speed = np.diff(result.poses[:, 0]) / 0.1  # (50,) m/s
    assert np.all(np.diff(speed[1:]) > 0) and 9.9 < speed[-1] <= 10.0, speed[-5:]


def test_stopped_lead_vehicle_is_followed_and_never_reached():
    api = _straight_road(speed_limit=10.0)
    lead = ("lead", "vehicle", 40.0, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0)
    result = _run(_scene(5.0, 8.0, [lead]), api)
    front = result.poses[:, 0] + 4.049  # Pacifica rear axle → front bumper
    assert front.max() < 40.0 - 2.0  # stays behind the lead's rear
    step = np.diff(result.poses[:, 0])
    assert np.all(np.diff(step[-20:]) < 0) and step[-1] < 0.2  # still braking, below 2 m/s at 5 s


def test_initially_overlapping_object_is_ignored_but_a_red_light_ahead_stops():
    api = _straight_road(speed_limit=10.0, length=60.0)
    overlapping = ("stuck", "vehicle", 7.0, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0)
    free = _run(_scene(5.0, 8.0), api)
    ignored = _run(_scene(5.0, 8.0, [overlapping]), api)
    assert np.array_equal(ignored.poses, free.poses)
    observation = closed_observation(_scene(5.0, 8.0, [overlapping]), api, load_route(api, ["100", "200", "101"]))
    assert observation.collided.tolist() == [True] and observation.collided_tokens == ("stuck",)

    stopped = _run(_scene(5.0, 8.0, red=["3"]), api)  # red light on connector 3 (x 60 … 70)
    assert (stopped.poses[:, 0] + 4.049).max() < 60.0
    # a red light the ego is already partly in is not "collided" (only full containment counts): it still stops the ego
    inside = _run(_scene(58.0, 2.0, red=["3"]), api)
    assert np.abs(np.diff(inside.poses[-10:, 0])).max() < 0.02


def test_leader_buffer_carries_velocity_and_rear_length_along_the_policies():
    mask = np.array([True, False, False, True, False, False])
    values = np.array([1.0, 9.0, 9.0, 4.0, 9.0, 9.0])
    group_start = np.array([0, 0, 0, 3, 3, 3])
    assert prop._forward_fill(mask, values, group_start).tolist() == [1.0, 1.0, 1.0, 4.0, 4.0, 4.0]
    assert prop._forward_fill(~mask, values, group_start).tolist() == [0.0, 9.0, 9.0, 0.0, 9.0, 9.0]


def test_route_correction_prepends_the_block_the_ego_starts_in():
    api = _straight_road()
    route = load_route(api, ["200", "101"])  # the log's route starts after the ego: backward search from 200
    assert correct_route(api, route, np.array([5.0, 0.0, 0.0])) == ["100", "200", "101"]
    # nothing leads back from the unconnected 102: the forward search from the ego's block finds 101
    assert correct_route(api, load_route(api, ["102", "101"]), np.array([5.0, 0.0, 0.0])) == ["100", "200", "101"]
    assert load_route(api, ["101", "101", "200"]).roadblock_ids == ("101", "200")  # duplicates dropped


def test_route_correction_inserts_missing_links_and_cuts_loops():
    from clear_data.pdm.closed.route import _remove_route_loops

    api = _straight_road()
    assert correct_route(api, load_route(api, ["100", "101"]), np.array([5.0, 0.0, 0.0])) == ["100", "200", "101"]

    # R0 → C1 → R2 → C3 → R4 where connector C3 overlaps C1 by 25 m²: the route is cut before C3
    polys = _obj([shapely.box(-20, 0, -10, 10), shapely.box(0, 0, 10, 10), shapely.box(20, 0, 30, 10),
                  shapely.box(5, 5, 15, 15), shapely.box(40, 0, 50, 10)])
    kind = np.array([ROADBLOCK, ROADBLOCK_CONNECTOR, ROADBLOCK, ROADBLOCK_CONNECTOR, ROADBLOCK], np.int8)
    base = _block_map([10, 11, 12, 13, 14], {0: [1], 1: [2], 2: [3], 3: [4]})
    blocks = BlockGraph(base.blocks.ids, kind, polys, base.blocks.interior, base.blocks.incoming, base.blocks.outgoing,
                        shapely.STRtree(polys))
    loop = MapApi("toy", base.lanes, blocks, base.intersection_ids, base.intersections, base.carpark_ids, base.carparks)
    assert _remove_route_loops(loop, [0, 1, 2, 3, 4]) == [0, 1, 2]
    grazing = _obj([*polys[:3], shapely.box(9.95, 0, 19.95, 10), polys[4]])  # 0.5 m² overlap: kept
    blocks = BlockGraph(base.blocks.ids, kind, grazing, base.blocks.interior, base.blocks.incoming, base.blocks.outgoing,
                        shapely.STRtree(grazing))
    loop = MapApi("toy", base.lanes, blocks, base.intersection_ids, base.intersections, base.carpark_ids, base.carparks)
    assert _remove_route_loops(loop, [0, 1, 2, 3, 4]) == [0, 1, 2, 3, 4]


def test_dead_end_starting_lane_keeps_the_deepest_expanded_lane():
    api = _straight_road()
    route = load_route(api, ["100", "200", "101"])
    drivable = build_drivable_map(api, np.array([6.461, 3.5]))
    start = starting_lane(api, route, drivable, np.array([5.0, 3.5, 0.0]))
    assert str(api.lanes.ids[start]) == "2"  # the left lane has no successor
    assert centerline_lanes(api, route, start) == [start]
    assert [str(api.lanes.ids[r]) for r in centerline_lanes(api, route, route.lane_row("1"))] == ["1", "3", "4"]


def test_batched_path_interpolation_and_lane_distance_equal_the_per_path_calls():
    from clear_data.pdm.scoring.metrics.lane_keeping import beyond_line

    s = np.arange(0.0, 120.0, 1.0)
    xy = np.column_stack([60 * np.sin(s / 60), 60 * (1 - np.cos(s / 60))])  # a 60 m arc
    heading = np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0]))
    path = PDMPath.from_poses(np.column_stack([xy, heading]))
    batch = prop.PathBatch.of([path, path.parallel(-1.0), path.parallel(1.0)])
    d = np.linspace(-3.0, 125.0, 400)
    for p in range(3):
        assert np.array_equal(batch.interpolate(np.full(len(d), p), d), batch.paths[p].interpolate(d))
    rng = np.random.default_rng(7)
    points = batch.paths[2].interpolate(rng.uniform(0, 119, 3000))[:, :2] + rng.normal(0, 0.3, (3000, 2))
    exact = shapely.distance(shapely.points(points), path.linestring) > 0.5
    assert np.array_equal(beyond_line(points, path.linestring, 0.5), exact)


def test_off_road_ego_falls_back_to_the_nearest_route_lane_and_default_speed():
    api = _straight_road()
    result = _run(_scene(5.0, 5.0, ego_y=10.0), api)
    assert result.starting_lane_id == "2"  # no route lane under the rear axle: the lane nearest the footprint
    assert np.all(result.poses[:, 1] == 3.5) and result.poses[0, 0] == 5.0  # starts at the projection onto lane 2
    nan_limit = prop.target_velocities(None, NAVSIM_V1.idm)
    assert nan_limit.tolist() == [3.0, 6.0, 9.0, 12.0, 15.0]  # no speed limit: fractions of 15 m/s


def test_object_manager_keeps_the_nearest_per_class_statics_first_and_drops_far_ones():
    api = _straight_road(length=200.0)
    cars = [(f"car{i}", "vehicle", 20.0 + 1.2 * i, 3.5, 0.0, 4.0, 2.0, 1.0, 0.0) for i in range(60)]  # 60 vehicles
    walkers = [(f"ped{i}", "pedestrian", 30.0 + i, 6.0, 0.0, 0.5, 0.5, 0.0, 0.0) for i in range(30)]
    others = [("cone", "traffic_cone", 50.0, 6.0, 0.0, 0.3, 0.3, 0.0, 0.0), ("far", "barrier", 300.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0),
              ("self", "ego", 5.0, 0.0, 0.0, 5.0, 2.0, 0.0, 0.0)]
    scene = _scene(5.0, 5.0, cars[::-1] + walkers + others)
    observation = closed_observation(scene, api, load_route(api, ["100", "200", "101"]))
    tokens = list(observation.tokens)
    assert tokens[0] == "cone" and "far" not in tokens and "self" not in tokens  # statics first; > 100 m and ego dropped
    assert tokens[1:51] == [f"car{i}" for i in range(50)]  # the 50 nearest vehicles, nearest first
    assert tokens[51:] == [f"ped{i}" for i in range(25)]  # then the 25 nearest pedestrians
    # agents move along their heading at |v|: a car backing up (heading opposite to its velocity) is flipped
    reversing = _scene(5.0, 5.0, [("rev", "vehicle", 40.0, 0.0, 0.0, 4.0, 2.0, -2.0, 0.0)])
    obs = closed_observation(reversing, api, load_route(api, ["100", "200", "101"]))
    assert obs.observation.x[10, 0] == pytest.approx(40.0 - 2.0 * 1.0) and obs.observation.x[11, 0] == obs.observation.x[10, 0]
