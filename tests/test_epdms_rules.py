"""Each EPDMS (NAVSIM v2) rule on a hand-built world: one straight eastbound road along y = 0.

    y =  6 ┌──────────────────────────── RB (roadblock) ─────────────────────────────┐
    y =  3 │  ┌──────────────── L (lane, on route; centreline y = 0) ───────────┐    │
    y = -3 │  └─────────────────────────────────────────────────────────────────┘    │
    y = -6 └───────────────────── [ optional INTERSECTION x0 … x1 ] ───────────────┘  x = -60 … 160

Metric rules take simulated states written directly (41 steps at 0.1 s); the human filter runs
end to end through ``score_candidates_v2`` on a hand-built v2 metric cache.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from clear_data.errors import ConfigError, ShapeError
from clear_data.pdm import config
from clear_data.pdm.cache.metric_cache import ORIGINAL, EgoPast, MetricCache
from clear_data.pdm.cache.metric_cache_v2 import remove_initial_overlaps
from clear_data.pdm.cache.observation import red_lights_from_status
from clear_data.pdm.records import DrivableMap, EgoState, Observation
from clear_data.pdm.scoring.aggregate import apply_human_filter, ep_v2, human_zero_metrics
from clear_data.pdm.scoring.batch import ScoringContext, SimulatedBatch, build_batch
from clear_data.pdm.scoring.evaluate import PreviousFrame, proposal_scores, score_candidates, with_extended_comfort
from clear_data.pdm.scoring.metrics.extended_comfort import extended_comfort, overlap_steps
from clear_data.pdm.scoring.metrics.history_comfort import history_comfort, history_states
from clear_data.pdm.scoring.metrics.lane_keeping import lane_keeping, longest_run
from clear_data.pdm.scoring.metrics.traffic_light import traffic_light_compliance
from clear_data.pdm.spatial.drivable import index_drivable_map
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.versions import EPDMS

T = 41
T0_US = 1_631_028_803_611_113
SPEED = 5.0


def _obj(values) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


def road(intersection: tuple[float, float] | None = None) -> DrivableMap:
    tokens, types = ["RB", "L"], [config.ROADBLOCK, config.LANE]
    polygons = [shapely.box(-60, -6, 160, 6), shapely.box(-60, -3, 160, 3)]
    if intersection is not None:
        tokens.append("I")
        types.append(config.INTERSECTION)
        polygons.append(shapely.box(intersection[0], -6, intersection[1], 6))
    return DrivableMap(_obj(tokens), np.asarray(types, dtype=np.int64), _obj(polygons))


def observation(objects=(), red_lights=(), steps: int = T) -> Observation:
    """objects: (token, category, x, y, length, width), static; red_lights: (token, polygon, present (steps,) bool)."""
    A = len(objects)
    col = lambda i, dtype=np.float64: np.asarray([o[i] for o in objects], dtype=dtype)  # noqa: E731
    agent = np.asarray([o[1] in ("vehicle", "pedestrian", "bicycle") for o in objects], dtype=bool)
    return Observation(
        tokens=_obj([o[0] for o in objects]), present=np.ones((steps, A), bool),
        x=np.broadcast_to(col(2), (steps, A)).copy(), y=np.broadcast_to(col(3), (steps, A)).copy(),
        heading=np.zeros((steps, A)), length=col(4), width=col(5), is_agent=agent, category=_obj([o[1] for o in objects]),
        unique_heading=np.zeros(A), unique_speed=np.zeros(A),
        red_light_tokens=_obj([r[0] for r in red_lights]), red_light_polygons=_obj([r[1] for r in red_lights]),
        red_light_present=np.stack([r[2] for r in red_lights], axis=-1) if red_lights else np.zeros((steps, 0), bool),
    )


def context(obs: Observation | None = None, intersection=None) -> ScoringContext:
    dmap = road(intersection)
    centerline = PDMPath.from_poses(np.column_stack([np.arange(-60.0, 161.0), np.zeros(221), np.zeros(221)]))
    return ScoringContext(obs if obs is not None else observation(), index_drivable_map(dmap, (0.0, 0.0)), centerline, ("L",))


def batch(s: np.ndarray, ctx: ScoringContext | None = None, history=None) -> SimulatedBatch:
    return build_batch(s, ctx if ctx is not None else context(), EPDMS.config.scorer, EPDMS.config.proposal_sampling, history)


def v2_metrics(s: np.ndarray, ctx: ScoringContext | None = None, history=None):
    """Every per-proposal v2 sub-score (name → MetricResult)."""
    return proposal_scores(EPDMS, batch(s, ctx, history))


def states(y=0.0, speed=SPEED, x0=0.0, n: int = 1) -> np.ndarray:
    """(n, 41, 11) straight eastbound states; ``y`` scalar or (41,) lateral position of the rear axle."""
    t = np.arange(T) * 0.1
    out = np.zeros((n, T, config.STATE_SIZE))
    out[..., config.X] = x0 + speed * t
    out[..., config.Y] = y
    out[..., config.VX] = speed
    return out


# ----------------------------------------------------------------------------- traffic lights


def test_red_light_status_is_held_for_five_steps():
    """Step t shows the status of iteration ⌊t / 5⌋: a light red from iteration 2 is present from step 10."""
    statuses = [[("7", False)]] * 2 + [[("7", True)]] * 7  # iterations 0 … 8
    tokens, polygons, present = red_lights_from_status(statuses, {"7": shapely.box(0, 0, 1, 1)}, T, hold=5)
    assert tokens.tolist() == ["red_light_7"]
    assert np.flatnonzero(present[:, 0]).tolist() == list(range(10, 41))
    _, _, none = red_lights_from_status(statuses, {"8": shapely.box(0, 0, 1, 1)}, T, hold=5)  # not on the route
    assert none.shape == (T, 0)


@pytest.mark.parametrize("red_from,tlc,step", [(0, 0.0, 20), (30, 0.0, 30), (41, 1.0, -1)])
def test_red_light_entered_after_t0(red_from, tlc, step):
    """The front enters the connector (x ≥ 14.049) at step 20; the light turns red at ``red_from``."""
    stop_line = shapely.box(14.049, -3, 40, 3)
    present = np.arange(T) >= red_from
    result = traffic_light_compliance(batch(states(), context(observation(red_lights=[("red_light_9", stop_line, present)]))))
    assert result.value.tolist() == [tlc]
    assert result.step.tolist() == [np.inf if step < 0 else float(step)]


def test_red_light_has_no_initial_exemption_and_ignores_collided_tokens():
    light = ("red_light_9", shapely.box(-10, -3, 10, 3), np.ones(T, bool))  # under the ego at t = 0
    ctx = context(observation(red_lights=[light]))
    ctx = ScoringContext(ctx.observation, ctx.drivable, ctx.centerline, ctx.route_lane_ids, collided_track_ids=("red_light_9",))
    m = v2_metrics(states(), ctx)
    assert m["tlc"].value.tolist() == [0.0] and m["tlc"].step.tolist() == [0.0] and m["tlc"].token.tolist() == ["red_light_9"]
    assert m["nc"].value.tolist() == [1.0]  # NC skips red lights
    green = ("red_light_9", shapely.box(-10, -3, 10, 3), np.arange(T) >= 5)  # red only after the ego left it
    assert v2_metrics(states(x0=10.0), context(observation(red_lights=[green])))["tlc"].value.tolist() == [1.0]


# ----------------------------------------------------------------------------- lane keeping


def test_longest_run_skips_without_resetting():
    exceeds = np.array([[1, 1, 0, 1, 1, 1]], bool)
    assert longest_run(exceeds, np.zeros_like(exceeds)).tolist() == [3]
    assert longest_run(exceeds, np.array([[0, 0, 1, 0, 0, 0]], bool)).tolist() == [5]  # the break was skipped
    assert longest_run(exceeds, np.array([[0, 0, 0, 1, 1, 0]], bool)).tolist() == [2]


def test_lane_keeping_deviation_inside_vs_outside_an_intersection():
    """1 m off the centreline for the whole 4 s: LK 0 on the open road, 1 when ≥ 22 of the steps are in an intersection."""
    offset = states(y=1.0)
    assert v2_metrics(offset, context())["lk"].value.tolist() == [0.0]
    # the centre (rear axle + 1.461 m) is inside x ∈ (4, 16) for steps 6 … 29: 15 counted steps remain
    assert v2_metrics(offset, context(intersection=(4.0, 16.0)))["lk"].value.tolist() == [1.0]
    # 0.4 m off is within the 0.5 m limit everywhere
    assert v2_metrics(states(y=0.4), context())["lk"].value.tolist() == [1.0]


def test_lane_keeping_needs_twenty_consecutive_steps():
    y = np.zeros(T)
    y[5:24] = 1.0  # 19 steps
    assert lane_keeping(batch(states(y=y))).value.tolist() == [1.0]
    y[24] = 1.0  # 20 steps
    assert lane_keeping(batch(states(y=y))).value.tolist() == [0.0]
    # a non-deviating step in the middle resets only outside an intersection
    y[25] = 1.0  # 21 steps
    y[14] = 0.0  # … broken into 9 + 11
    assert lane_keeping(batch(states(y=y))).value.tolist() == [1.0]
    # the centre (rear axle + 1.461 m) is in x ∈ (8.3, 8.6) at step 14 only
    assert lane_keeping(batch(states(y=y), context(intersection=(8.3, 8.6)))).value.tolist() == [0.0]


def test_driving_direction_ignores_intersection_steps():
    """Off the route lane (centre at y = 4.5) for 4 s: 5 m per 1 s window → DDC ½; inside an intersection → 1."""
    assert v2_metrics(states(y=4.5), context())["ddc"].value.tolist() == [0.5]
    assert v2_metrics(states(y=4.5), context(intersection=(-10.0, 40.0)))["ddc"].value.tolist() == [1.0]


# ----------------------------------------------------------------------------- history comfort


def _past(ax_recent: float = 0.0, span_us: int = 1_500_000):
    """Logged ego at t0 − 1.5 s … t0 cruising at 5 m/s; ``ax_recent`` logged at t0 − 0.5 s and t0."""
    time_us = T0_US + np.array([-span_us, -1_000_000, -500_000, 0], dtype=np.int64)
    past = np.zeros((4, config.STATE_SIZE))
    past[:, config.X] = SPEED * (time_us - T0_US) * 1e-6
    past[:, config.VX] = SPEED
    past[2:, config.AX] = ax_recent
    return time_us, past


def test_history_resampling_length_depends_on_the_real_span():
    assert history_states(*_past()).shape == (14, config.STATE_SIZE)  # t0 − 1.5 s … t0 − 0.2 s
    assert history_states(*_past(span_us=1_500_001)).shape == (15, config.STATE_SIZE)


def test_history_comfort_violated_only_through_the_logged_past():
    future = states()  # constant speed: comfortable on its own
    calm, jumpy = history_states(*_past()), history_states(*_past(ax_recent=6.0))  # 6 m/s² over the last 0.5 s
    assert history_comfort(batch(future)).value.tolist() == [1.0]
    assert history_comfort(batch(future, history=calm)).value.tolist() == [1.0]
    assert history_comfort(batch(future, history=jumpy)).value.tolist() == [0.0]
    assert v2_metrics(future, context(), history=jumpy)["hc"].value.tolist() == [0.0]


def test_history_comfort_uses_centre_acceleration():
    """Yaw acceleration moves the centre's longitudinal acceleration by 1.461·α (rear axle ax = 0)."""
    future = states()
    future[..., config.ANGULAR_ACCEL] = 2.0  # 2.92 m/s² at the centre: over the +2.40 bound
    calm = history_states(*_past())
    assert history_comfort(batch(future, history=calm)).value.tolist() == [0.0]
    future[..., config.ANGULAR_ACCEL] = 1.0  # 1.46 m/s²
    assert history_comfort(batch(future, history=calm)).value.tolist() == [1.0]


# ----------------------------------------------------------------------------- TTC, EP, aggregation


@pytest.mark.parametrize("x_rear,ttc", [(20.0, 0.0), (25.5, 1.0)])
def test_ttc_is_checked_up_to_step_31_only(x_rear, ttc):
    """A barrier ahead: the 0.9 s projection reaches x = 20 at step 23, x = 25.5 only at step 34."""
    barrier = ("b", "barrier", x_rear + 0.5, 0.0, 1.0, 4.0)
    assert v2_metrics(states(), context(observation([barrier])))["ttc"].value.tolist() == [ttc]


def test_ep_unmasked_numerator_masked_maximum_clip_and_threshold():
    raw = np.array([10.0, 20.0, 30.0])
    multiplicative = np.array([1.0, 1.0, 0.0])  # the farthest one fails
    assert ep_v2(raw, multiplicative).tolist() == [0.5, 1.0, 1.0]  # max over passing ones; 30/20 clipped
    assert ep_v2(np.array([1.0, 4.0]), np.array([1.0, 0.0])).tolist() == [1.0, 1.0]  # max ≤ 5 m: 1 for all
    paired = ep_v2(np.array([10.0, 2.0]), np.array([1.0, 1.0]), reference_masked=20.0)
    assert paired.tolist() == [0.5, 0.1]  # each against the reference only


def test_epdms_weights_and_missing_ec():
    ones, zeros = np.ones(2), np.zeros(2)
    ec = np.array([np.nan, 0.0])
    score = EPDMS.aggregate(dict(nc=ones, dac=ones, ddc=np.array([1.0, 0.5]), tlc=ones, ep=ones, ttc=ones, lk=zeros, hc=ones, ec=ec))
    assert score.tolist() == [12.0 / 14.0, 0.5 * 12.0 / 16.0]


# ----------------------------------------------------------------------------- extended comfort


def _turning(rate: float) -> np.ndarray:
    s = states()
    s[..., config.HEADING] = rate * np.arange(T) * 0.1
    return s


def test_extended_comfort_present_and_absent():
    assert overlap_steps(0.5) == 5 and overlap_steps(0.45) == 4
    with pytest.raises(ConfigError):
        overlap_steps(0.6)
    now = states(n=3)
    prev = np.concatenate([states(x0=-2.5), _turning(0.5), np.full((1, T, config.STATE_SIZE), np.nan)])
    # 1: the same motion 0.5 s earlier agrees; 2: a turning plan disagrees; 3: no previous plan
    assert np.array_equal(extended_comfort(now, prev, 0.5), [1.0, 0.0, np.nan], equal_nan=True)


def test_ec_enters_epdms_only_when_present(tiny_cache):
    poses = _relative_poses(np.zeros(8))[None]
    alone = score_candidates(EPDMS, tiny_cache, poses)
    assert np.isnan(alone["ec"]).all() and alone["epdms"].tolist() == [1.0]
    previous = PreviousFrame(_turning(0.5), tiny_cache.ego.time_us - 500_000)
    paired = with_extended_comfort(EPDMS, alone, previous)
    assert paired["ec"].tolist() == [0.0] and paired["epdms"].tolist() == [14.0 / 16.0]
    direct = score_candidates(EPDMS, tiny_cache, poses, previous=previous)
    assert direct["ec"].tobytes() == paired["ec"].tobytes() and direct["epdms"].tobytes() == paired["epdms"].tobytes()
    with pytest.raises(ShapeError):
        with_extended_comfort(EPDMS, alone, PreviousFrame(states(n=2), tiny_cache.ego.time_us - 500_000))


# ----------------------------------------------------------------------------- human penalty filter


def test_human_filter_rule():
    assert human_zero_metrics({"nc": 0.5, "dac": 1.0, "ddc": 0.0, "tlc": 1.0, "ep": 1.0, "ttc": 0.0, "lk": 1.0,
                               "hc": 1.0}, EPDMS.filtered) == ("ddc", "ttc")
    values = {"nc": np.array([0.0, 0.5]), "ttc": np.array([0.0, 1.0])}
    out = apply_human_filter(values, ("ttc",))
    assert out["ttc"].tolist() == [1.0, 1.0] and out["nc"].tolist() == [0.0, 0.5]


def _relative_poses(y: np.ndarray) -> np.ndarray:
    """8 poses at 0.5 … 4 s, 5 m/s, lateral offsets ``y`` (8,)."""
    return np.column_stack([SPEED * 0.5 * np.arange(1, 9), y, np.zeros(8)])


@pytest.fixture(scope="module")
def tiny_cache() -> MetricCache:
    """The road with a barrier at x = 16, y = 3; the logged human veers 2.5 m left of the centreline into it."""
    ego = EgoState(np.zeros(3), np.array([SPEED, 0.0]), np.zeros(2), T0_US)
    ctx = context(observation([("barrier", "barrier", 16.0, 3.0, 1.0, 0.6)]))
    k = np.arange(51)
    return MetricCache(
        scene_token="0123456789abcdef", log_name="toy", map_location="toy", ego=ego,
        pdm_closed_poses=np.column_stack([0.5 * k, np.zeros(51), np.zeros(51)]), pdm_closed_time_us=T0_US + 100_000 * k,
        centerline=ctx.centerline.poses, route_lane_ids=("L",), route_roadblock_ids=("RB",), drivable=road(),
        observation=ctx.observation, scene_type=ORIGINAL, human_poses=_relative_poses(np.full(8, 2.5)), past=EgoPast(*_past()),
    )


def test_human_filter_turns_a_zero_into_one_but_not_a_half(tiny_cache):
    poses = np.stack([_relative_poses(np.zeros(8)), tiny_cache.human_poses])  # centre line; the human's path
    human = score_candidates(EPDMS, tiny_cache, tiny_cache.human_poses[None], human_filter=False)
    assert (human["nc"][0], human["lk"][0], human["ttc"][0]) == (0.5, 0.0, 0.0)  # hits the barrier, > 0.5 m off for > 2 s
    raw = score_candidates(EPDMS, tiny_cache, poses, human_filter=False)
    assert raw["nc"].tolist() == [1.0, 0.5] and raw["lk"].tolist() == [1.0, 0.0] and raw["ttc"].tolist() == [1.0, 0.0]
    filtered = score_candidates(EPDMS, tiny_cache, poses)
    assert filtered.human_failed == ("ttc", "lk") and filtered.human_filter_applied
    assert filtered["lk"].tolist() == [1.0, 1.0] and filtered["ttc"].tolist() == [1.0, 1.0]  # 0 → 1
    assert filtered["nc"].tolist() == [1.0, 0.5]  # the human's 0.5 does not trigger
    assert filtered["collision_step"][1] == raw["collision_step"][1] >= 0  # provenance stays raw
    assert filtered["epdms"][1] == 0.5 * (5 * filtered["ep"][1] + 5 + 2 + 2) / 14


def test_human_filter_never_runs_on_synthetic_scenes(tiny_cache):
    from dataclasses import replace

    synthetic = replace(tiny_cache, scene_type=1, human_poses=None)
    scores = score_candidates(EPDMS, synthetic, tiny_cache.human_poses[None])
    assert not scores.human_filter_applied and scores.human_failed == () and scores["lk"].tolist() == [0.0]


# ----------------------------------------------------------------------------- log replay


def test_log_replay_removes_objects_touching_the_initial_ego_box():
    """The ego box spans x ∈ [-1.127, 4.049], y ∈ ±1.1485 at t = 0."""
    obs = observation([("touch", "barrier", 4.049 + 0.5, 0.0, 1.0, 1.0),  # rear edge exactly on the front bumper
                       ("apart", "vehicle", 4.049 + 0.51, 0.0, 1.0, 1.0),
                       ("later", "pedestrian", 30.0, 0.0, 1.0, 1.0)])
    obs.x[1:, 2] = 1.0  # "later" walks onto the ego's spot only after t = 0
    obs.present[0, 1] = False  # "apart" is absent at t = 0
    obs.x[0, 1] = np.nan
    kept, removed = remove_initial_overlaps(obs, np.zeros(3))
    assert removed == ("touch",)
    assert kept.tokens.tolist() == ["apart", "later"] and kept.x.shape == (T, 2)
    assert np.array_equal(kept.x[:, 1], obs.x[:, 2], equal_nan=True)
