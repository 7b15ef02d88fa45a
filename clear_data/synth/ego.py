"""Where a log starts the ego and what its 20 s will show.

A logged driver is mostly on the move: it turns (both ways), changes lanes for a turn or to pass a
slow car, and now and then stops for a red light. Starting it at a random station of a random road
instead shows mostly waiting. So the ego's route turns at most junctions (``ego_moves``) and the
ego is placed to reach its first junction a few seconds into the log; on multi-lane roads it is
sometimes placed further back in the lane next to the one its turn needs, to change lanes inside
the log, or behind a slow vehicle it will pass. Some logs (``ego_wait_every``) show it waiting at
a red light throughout, as many NAVSIM scenes do. (:mod:`clear_data.synth.timing` then times the
signals of its junctions.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.geometry import EGO_FRONT_LENGTH
from clear_data.synth.lanenet import LaneNet
from clear_data.synth.params import SynthParams
from clear_data.synth.routes import Route, plan_route
from clear_data.synth.traffic import STOP_MARGIN

V_PLAN = 0.8  # fraction of the speed limit the ego is assumed to drive at when it is placed
LC_ROOM = 60.0  # m of road per lane change (as plan_route assumes)
OVERTAKE_ROOM = 120.0  # m of road left that overtaking needs (traffic._target_lane)


@dataclass(frozen=True)
class EgoStart:
    route: Route  # entry_offset[0] is the start lane's offset
    lane: int
    s: float  # m, station on the first roadblock
    lc_start: float  # m before a road's end from which it changes to the lane its next turn needs
    slow_lead: float  # m ahead in its lane to put a slow vehicle it will pass (0: none)
    gap_lane: int = -1  # lane of its first road kept free of traffic over stations ``gap`` (its lane change)
    gap: tuple[float, float] = (0.0, 0.0)
    waits: bool = False  # at rest at the stop line of its first junction, whose light stays red through the log


def _waiting_start(net: LaneNet, rng, params: SynthParams, duration: float) -> EgoStart:
    """At the stop line of a movement whose red lasts longer than a log (its plan then holds it red)."""
    conn = np.flatnonzero(net.is_conn)
    red = (net.sig_cycle - (net.sig_amber_end - net.sig_start))[conn]  # (C,) s
    room = net.length[net.from_block[conn]] > 60.0
    ok = conn[(red >= params.ego_wait_red) & room]
    c = int(rng.choice(ok)) if len(ok) else int(conn[np.argmax(np.where(room, red, -1.0))])
    block, lane = int(net.from_block[c]), int(net.from_index[c])
    s = float(net.length[block]) - EGO_FRONT_LENGTH - STOP_MARGIN - float(rng.uniform(0.2, 1.0))
    moves = dict(zip(("straight", "near", "far"), params.ego_moves))
    route = plan_route(net, block, lane, s, 18.0 * duration + 250.0, rng, avoid_revisit=True, weights=moves, first=c)
    return EgoStart(route, lane, s, float(rng.uniform(*params.ego_lc_start)), 0.0, waits=True)


def place_ego(net: LaneNet, rng, params: SynthParams, duration: float, waits: bool = False) -> EgoStart:
    """Start block, lane and station of the ego and its route (the route reaches far past the log); ``waits``:
    a log of the ego waiting at a red light throughout."""
    if waits:
        return _waiting_start(net, rng, params, duration)
    weights = net.length[:net.n_blocks] * net.lane_count
    block = int(rng.choice(net.n_blocks, p=weights / weights.sum()))
    count = int(net.lane_count[block])
    lane = int(rng.integers(count))
    length = float(net.length[block])
    v_plan = V_PLAN * float(net.limit[block])
    approach = v_plan * (params.warmup_s + float(rng.uniform(*params.ego_arrival)))  # m to the first junction
    moves = dict(zip(("straight", "near", "far"), params.ego_moves))
    route = plan_route(net, block, lane, max(length - approach, 0.0), 18.0 * duration + 250.0, rng,
                       avoid_revisit=True, weights=moves, any_lane=True)
    need = route.exit_lane[0]
    lc_start = float(rng.uniform(*params.ego_lc_start))
    slow_lead, gap_lane = 0.0, -1
    story = rng.random()
    if count >= 2 and need >= 0 and story < params.ego_lc_story_p:
        # next to the lane its turn needs, far enough back to change lanes a few seconds into the log
        others = [ln for ln in (need - 1, need + 1) if 0 <= ln < count]
        story_start = float(rng.uniform(*params.ego_lc_story_start))
        far_back = story_start + v_plan * (params.warmup_s + float(rng.uniform(*params.ego_lc_time)))
        if far_back <= length - 5.0:
            lane, approach, lc_start, gap_lane = others[int(rng.integers(len(others)))], far_back, story_start, need
    elif count >= 2 and story < params.ego_lc_story_p + params.ego_overtake_p:
        # behind a slow vehicle with room to pass it after the warm-up
        gap = float(rng.uniform(*params.ego_overtake_gap))  # it closes in to pass a few seconds into the log
        far_back = v_plan * (params.warmup_s + 5.0) + OVERTAKE_ROOM + LC_ROOM  # with room to pass and to get back
        if far_back <= length - 5.0:
            approach, slow_lead = max(approach, far_back), gap
    s = float(np.clip(length - approach, 5.0, max(6.0, length - 25.0)))
    if need >= 0 and need != lane and length - s < lc_start + LC_ROOM * (abs(need - lane) - 1):
        lane = need  # it would start its lane change at once (or too late): start in the lane the turn needs
    route = Route(route.pieces, route.exit_lane, [float(net.lane_offsets[block, lane])] + route.entry_offset[1:])
    return EgoStart(route, lane, s, lc_start, slow_lead, gap_lane, (s - 30.0, length))
