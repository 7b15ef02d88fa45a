"""Who is on the road: the ego and its route, other vehicles, cyclists, a blocking obstacle,
pedestrians and static objects, drawn around the ego's route corridor.

Routes choose a movement at every junction (straight / near turn / far turn) and, for it, the
connector leaving the lane closest to the one the vehicle is in, so lane changes happen only
where a turn needs them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clear_data.geometry import EGO_FRONT_LENGTH, EGO_LENGTH, EGO_REAR_LENGTH, EGO_WIDTH
from clear_data.synth.lanenet import LaneNet
from clear_data.synth.params import TURN_STRAIGHT, SynthParams
from clear_data.synth.traffic import CAR, CYCLIST, EGO, OBSTACLE, Fleet

EGO_HEIGHT = 1.777
MOVE_WEIGHTS = {"straight": 0.5, "near": 0.25, "far": 0.25}


@dataclass(frozen=True)
class Route:
    pieces: list[int]
    exit_lane: list[int]  # per piece: lane needed at its end (-1: any / connector)
    entry_offset: list[float]  # per piece: lateral offset it is entered at

    @property
    def blocks(self) -> list[int]:
        return self.pieces[0::2]


def plan_route(net: LaneNet, block: int, lane: int, s0: float, min_length: float, rng,
               allow_far: bool = True, avoid_revisit: bool = False) -> Route:
    pieces, exits, entry = [block], [], [float(net.lane_offsets[block, lane])]
    total, cur, cur_lane = net.length[block] - s0, block, lane
    visited = {int(net.block_end[block])}
    while total < min_length:
        options = net.block_out[cur]
        moves = sorted({int(net.to_block[o]) for o in options})
        kinds = {}
        for o in options:
            kinds[int(net.to_block[o])] = ("straight" if net.turn[o] == TURN_STRAIGHT else "far" if net.far_turn[o] else "near")
        moves = [b for b in moves if allow_far or kinds[b] != "far"] or moves
        room = net.length[cur] - (s0 if len(pieces) == 1 else 0.0) - 20.0
        reach = [b for b in moves if min(abs(int(net.from_index[o]) - cur_lane) for o in options
                                         if net.to_block[o] == b) * 60.0 <= room]
        moves = reach or moves  # turns that need more lane changes than the road has room for are skipped
        if avoid_revisit:
            moves = [b for b in moves if int(net.block_end[b]) not in visited] or moves
        w = np.array([MOVE_WEIGHTS[kinds[b]] for b in moves])
        nxt = moves[int(rng.choice(len(moves), p=w / w.sum()))]
        conns = [int(o) for o in options if net.to_block[o] == nxt]
        conn = min(conns, key=lambda o: abs(int(net.from_index[o]) - cur_lane))
        exits += [int(net.from_index[conn]), -1]
        pieces += [conn, nxt]
        entry += [0.0, float(net.lane_offsets[nxt, net.to_index[conn]])]
        total += net.length[conn] + net.length[nxt]
        cur, cur_lane = nxt, int(net.to_index[conn])
        visited.add(int(net.block_end[nxt]))
    exits.append(-1)
    return Route(pieces, exits, entry)


def corridor(net: LaneNet, route: Route, s0: float, length: float) -> np.ndarray:
    """(K, 2) points every ~5 m along the route's reference lines, from station s0 for ``length`` m."""
    pts, start = [], -s0
    for p in route.pieces:
        ref = net.xy[net.ref_start[p]:net.ref_start[p] + net.ref_count[p]]
        stations = start + np.arange(len(ref)) * net.ref_step[p]
        keep = (stations >= 0) & (stations <= length)
        pts.append(ref[keep][::5])
        start += net.length[p]
        if start > length:
            break
    return np.concatenate(pts)


@dataclass
class _Spec:
    kind: int
    length: float
    width: float
    height: float
    front: float
    rear: float
    factor: float
    a_max: float
    b_comf: float
    b_max: float
    jerk: float
    headway: float
    gap0: float
    lat_acc: float
    overtakes: bool
    route: Route
    s: float
    v: float
    d: float


def _vehicle_spec(rng, kind: int, route: Route, s: float, v: float, d: float) -> _Spec:
    if kind == EGO:
        return _Spec(EGO, EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT, EGO_FRONT_LENGTH, EGO_REAR_LENGTH, float(rng.uniform(0.85, 1.0)),
                     1.2, 1.8, 4.0, 2.5, 1.6, 3.0, 1.5, True, route, s, v, d)
    if kind == CYCLIST:
        return _Spec(CYCLIST, 1.8, 0.7, 1.7, 0.9, 0.9, 1.0, 1.0, 1.5, 4.0, 4.0, 1.2, 1.5, 1.5, False, route, s, v, d)
    if kind == OBSTACLE:
        return _Spec(OBSTACLE, 4.6, 1.9, 1.6, 2.3, 2.3, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, False, route, s, 0.0, d)
    big = rng.random() < 0.1
    length = float(rng.uniform(7.0, 11.0) if big else rng.uniform(4.2, 5.2))
    width = float(rng.uniform(2.4, 2.6) if big else rng.uniform(1.75, 2.05))
    height = float(rng.uniform(2.8, 3.5) if big else rng.uniform(1.4, 1.9))
    return _Spec(CAR, length, width, height, length / 2, length / 2, float(rng.uniform(0.8, 1.1)),
                 float(rng.uniform(1.0, 1.8)), 2.0, 6.0, 6.0, float(rng.uniform(1.0, 1.6)), 2.0,
                 float(rng.uniform(2.0, 3.0)), bool(rng.random() < 0.8), route, s, v, d)


def _free(placed: list[_Spec], block: int, s: float, d: float, length: float, speed: float) -> bool:
    for p in placed:
        if p.route.pieces[0] == block and abs(p.d - d) < 2.0:
            gap = abs(p.s - s) - (p.length + length) / 2
            if gap < 4.0 + 1.2 * max(speed, p.v):
                return False
    return True


def spawn_fleet(net: LaneNet, rng, params: SynthParams, duration: float) -> tuple[Fleet, Route, list[str]]:
    """The ego (index 0) and the vehicles around the part of its route it will drive; gt class names."""
    weights = net.length[:net.n_blocks] * net.lane_count
    block = int(rng.choice(net.n_blocks, p=weights / weights.sum()))
    lane = int(rng.integers(net.lane_count[block]))
    length = float(net.length[block])
    if rng.random() < 0.5:  # often close to a junction: turns, signals, crossings
        s_ego = float(rng.uniform(max(5.0, length - 110.0), max(6.0, length - 25.0)))
    else:
        s_ego = float(rng.uniform(5.0, max(6.0, length - 40.0)))
    limit = float(net.limit[block])
    route = plan_route(net, block, lane, s_ego, 18.0 * duration + 250.0, rng, avoid_revisit=True)
    need = route.exit_lane[0]
    if need >= 0 and need != lane and net.length[block] - s_ego < 60.0 * abs(need - lane) + 40.0:
        lane = need  # no room to change lanes before the first junction: start in the lane the turn needs
        route = Route(route.pieces, route.exit_lane, [float(net.lane_offsets[block, lane])] + route.entry_offset[1:])
    v_ego = 0.0 if rng.random() < 0.1 else float(rng.uniform(0.5, 1.0) * limit)
    v_ego = min(v_ego, float(np.sqrt(2 * 2.0 * max(net.length[block] - s_ego - 10.0, 0.0))))
    placed = [_vehicle_spec(rng, EGO, route, s_ego, v_ego, route.entry_offset[0])]
    names = ["ego"]

    if rng.random() < params.obstacle_p:  # a stopped vehicle and cones in a kerb lane ahead on the route
        ahead = net.length[block] - s_ego
        for r in range(2, len(route.pieces), 2):
            b = route.pieces[r]
            if net.lane_count[b] >= 2 and net.length[b] > 110 and ahead > 30:
                kerb = 0 if net.lane_offsets[b, 0] > 0 else int(net.lane_count[b]) - 1
                s_obs = float(rng.uniform(40.0, net.length[b] - 70.0))
                d = float(net.lane_offsets[b, kerb])
                solo = Route([b], [-1], [d])
                placed.append(_vehicle_spec(rng, OBSTACLE, solo, s_obs, 0.0, d))
                names.append("vehicle")
                for gap in (4.5, 8.0):
                    cone = _Spec(OBSTACLE, 0.4, 0.4, 0.7, 0.2, 0.2, 0.0, 1.0, 1, 1, 1, 1, 1, 1, False, solo, s_obs - gap, 0.0, d)
                    placed.append(cone)
                    names.append("traffic_cone")
                break
            ahead += net.length[b] + net.length[route.pieces[r - 1]]

    near = cKDTree(corridor(net, route, s_ego, params.corridor_speed * duration))
    block_pts = [net.xy[net.ref_start[b]:net.ref_start[b] + net.ref_count[b]] for b in range(net.n_blocks)]

    def add(kind: int, b: int, ln: int, s: float) -> bool:
        d = float(net.lane_offsets[b, ln])
        spec_probe = _vehicle_spec(rng, kind, Route([b], [-1], [d]), s, 0.0, d)
        want = float(net.limit[b]) * spec_probe.factor
        if kind == CYCLIST:
            want = float(rng.uniform(3.5, 6.0))
            spec_probe.factor = want / float(net.limit[b])
        v = float(rng.uniform(0.6, 1.0) * want)
        v = min(v, float(np.sqrt(2 * 2.5 * max(net.length[b] - s - 10.0, 0.0))))
        if not _free(placed, b, s, d, spec_probe.length, v):
            return False
        r = plan_route(net, b, ln, s, max(spec_probe.factor * float(net.limit.max()), 4.0) * duration + 150.0, rng,
                       allow_far=kind != CYCLIST)
        spec_probe.route, spec_probe.v = r, v
        placed.append(spec_probe)
        names.append("bicycle" if kind == CYCLIST else "vehicle")
        return True

    if rng.random() < params.lead_p and net.length[block] - s_ego > 30:
        add(CAR, block, lane, float(s_ego + rng.uniform(14.0, min(45.0, net.length[block] - s_ego - 8.0))))
    if rng.random() < 0.7:  # oncoming traffic on the other half of the ego's road
        opp = block ^ 1
        s_here = net.length[opp] - s_ego
        for _ in range(int(rng.integers(1, 3))):
            s = float(s_here - rng.uniform(20.0, 90.0))
            if 0 < s < net.length[opp]:
                add(CAR, opp, int(rng.integers(net.lane_count[opp])), s)
    n_cars = int(rng.integers(params.vehicles[0], params.vehicles[1] + 1))
    n_bikes = int(rng.integers(params.cyclists[0], params.cyclists[1] + 1))
    for kind, count in ((CAR, n_cars), (CYCLIST, n_bikes)):
        done = 0
        for _ in range(count * 4):
            if done >= count:
                break
            b = int(rng.choice(net.n_blocks, p=weights / weights.sum()))
            s = float(rng.uniform(2.0, net.length[b] - 2.0))
            xy = block_pts[b][min(int(s / net.ref_step[b]), len(block_pts[b]) - 1)]
            if near.query(xy)[0] > params.spawn_radius:
                continue
            kerb = 0 if net.lane_offsets[b, 0] > 0 else int(net.lane_count[b]) - 1
            ln = kerb if kind == CYCLIST else int(rng.integers(net.lane_count[b]))
            done += add(kind, b, ln, s)
    return _fleet(placed), route, names


def _fleet(specs: list[_Spec]) -> Fleet:
    r = max(len(s.route.pieces) for s in specs)
    route = np.full((len(specs), r), -1, dtype=np.int64)
    exit_lane = np.full((len(specs), r), -1, dtype=np.int64)
    entry = np.zeros((len(specs), r))
    for i, s in enumerate(specs):
        n = len(s.route.pieces)
        route[i, :n], exit_lane[i, :n], entry[i, :n] = s.route.pieces, s.route.exit_lane, s.route.entry_offset
    col = lambda name, dtype=np.float64: np.array([getattr(s, name) for s in specs], dtype=dtype)  # noqa: E731
    return Fleet(
        kind=col("kind", np.int64), length=col("length"), width=col("width"), height=col("height"), front=col("front"),
        rear=col("rear"), speed_factor=col("factor"), a_max=col("a_max"), b_comf=col("b_comf"), b_max=col("b_max"),
        jerk=col("jerk"), headway=col("headway"), gap0=col("gap0"), lat_acc=col("lat_acc"),
        overtakes=col("overtakes", bool), route=route, route_len=np.array([len(s.route.pieces) for s in specs]),
        exit_lane=exit_lane, entry_offset=entry, init_s=col("s"), init_v=col("v"), init_d=col("d"),
    )
