"""Who is on the road: the ego (placed by :mod:`clear_data.synth.ego`), other vehicles, cyclists and
a blocking obstacle, drawn around the ego's route corridor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clear_data.geometry import EGO_FRONT_LENGTH, EGO_LENGTH, EGO_REAR_LENGTH, EGO_WIDTH
from clear_data.synth.ego import place_ego
from clear_data.synth.lanenet import LaneNet
from clear_data.synth.params import SynthParams
from clear_data.synth.routes import Route, corridor, ego_way, plan_route
from clear_data.synth.traffic import CAR, CYCLIST, EGO, OBSTACLE, Fleet

EGO_HEIGHT = 1.777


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
    lc_start: float
    route: Route
    s: float
    v: float
    d: float


def _ego_spec(rng, params: SynthParams, route: Route, s: float, v: float, d: float) -> _Spec:
    return _Spec(EGO, EGO_LENGTH, EGO_WIDTH, EGO_HEIGHT, EGO_FRONT_LENGTH, EGO_REAR_LENGTH,
                 float(rng.uniform(*params.ego_speed_factor)), 1.5, 1.8, 4.0, 2.5, 1.6, 3.0, params.ego_lat_acc, True,
                 np.inf, route, s, v, d)


def _vehicle_spec(rng, kind: int, route: Route, s: float, v: float, d: float) -> _Spec:
    if kind == CYCLIST:
        return _Spec(CYCLIST, 1.8, 0.7, 1.7, 0.9, 0.9, 1.0, 1.0, 1.5, 4.0, 4.0, 1.2, 1.5, 1.5, False, np.inf, route, s, v, d)
    if kind == OBSTACLE:
        return _Spec(OBSTACLE, 4.6, 1.9, 1.6, 2.3, 2.3, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, False, np.inf, route, s, 0.0, d)
    big = rng.random() < 0.1
    length = float(rng.uniform(7.0, 11.0) if big else rng.uniform(4.2, 5.2))
    width = float(rng.uniform(2.4, 2.6) if big else rng.uniform(1.75, 2.05))
    height = float(rng.uniform(2.8, 3.5) if big else rng.uniform(1.4, 1.9))
    return _Spec(CAR, length, width, height, length / 2, length / 2, float(rng.uniform(0.8, 1.1)),
                 float(rng.uniform(1.0, 1.8)), 2.0, 6.0, 6.0, float(rng.uniform(1.0, 1.6)), 2.0,
                 float(rng.uniform(2.0, 3.0)), bool(rng.random() < 0.8), np.inf, route, s, v, d)


def _free(placed: list[_Spec], block: int, s: float, d: float, length: float, speed: float) -> bool:
    for p in placed:
        if p.route.pieces[0] == block and abs(p.d - d) < 2.0:
            gap = abs(p.s - s) - (p.length + length) / 2
            if gap < 4.0 + 1.2 * max(speed, p.v):
                return False
    return True


def spawn_fleet(net: LaneNet, rng, params: SynthParams, duration: float,
                waits: bool = False) -> tuple[Fleet, Route, list[str]]:
    """The ego (index 0) and the vehicles around the part of its route it will drive; gt class names.
    ``waits``: the ego starts at rest at a stop line (:func:`clear_data.synth.ego.place_ego`)."""
    start = place_ego(net, rng, params, duration, waits)
    route, lane, s_ego = start.route, start.lane, start.s
    block = route.pieces[0]
    limit = float(net.limit[block])
    weights = net.length[:net.n_blocks] * net.lane_count
    v_ego = 0.0 if rng.random() < 0.1 or start.waits else float(rng.uniform(0.5, 1.0) * limit)
    v_ego = min(v_ego, float(np.sqrt(2 * 2.0 * max(net.length[block] - s_ego - 10.0, 0.0))))
    placed = [_ego_spec(rng, params, route, s_ego, v_ego, route.entry_offset[0])]
    placed[0].lc_start = start.lc_start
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
                    cone = _Spec(OBSTACLE, 0.4, 0.4, 0.7, 0.2, 0.2, 0.0, 1.0, 1, 1, 1, 1, 1, 1, False, np.inf, solo, s_obs - gap,
                                 0.0, d)
                    placed.append(cone)
                    names.append("traffic_cone")
                break
            ahead += net.length[b] + net.length[route.pieces[r - 1]]

    near = cKDTree(corridor(net, route, s_ego, params.corridor_speed * duration))
    block_pts = [net.xy[net.ref_start[b]:net.ref_start[b] + net.ref_count[b]] for b in range(net.n_blocks)]

    way = ego_way(net, route)

    def add(kind: int, b: int, ln: int, s: float, factor: float = 0.0) -> bool:
        d = float(net.lane_offsets[b, ln])
        spec_probe = _vehicle_spec(rng, kind, Route([b], [-1], [d]), s, 0.0, d)
        spec_probe.factor = factor or spec_probe.factor
        want = float(net.limit[b]) * spec_probe.factor
        if kind == CYCLIST:
            want = float(rng.uniform(3.5, 6.0))
            spec_probe.factor = want / float(net.limit[b])
        v = float(rng.uniform(0.6, 1.0) * want) if not factor else want  # (a slow vehicle already at its pace)
        v = min(v, float(np.sqrt(2 * 2.5 * max(net.length[b] - s - 10.0, 0.0))))
        if not _free(placed, b, s, d, spec_probe.length, v):
            return False
        if b == block and ln == start.gap_lane and start.gap[0] <= s <= start.gap[1]:
            return False  # the gap the ego's lane change goes into
        r = plan_route(net, b, ln, s, max(spec_probe.factor * float(net.limit.max()), 4.0) * duration + 150.0, rng,
                       allow_far=kind != CYCLIST, way=way)
        if r.exit_lane[0] >= 0 and abs(r.exit_lane[0] - ln) * 60.0 > net.length[b] - s - 20.0:
            return False  # it could not reach the lane its turn leaves from: it would stand at the stop line for good
        spec_probe.route, spec_probe.v = r, v
        placed.append(spec_probe)
        names.append("bicycle" if kind == CYCLIST else "vehicle")
        return True

    if start.slow_lead > 0:
        add(CAR, block, lane, s_ego + start.slow_lead, float(rng.uniform(*params.slow_lead_factor)))
    elif rng.random() < params.lead_p and net.length[block] - s_ego > 30:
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
        overtakes=col("overtakes", bool), lc_start=col("lc_start"), route=route, route_len=np.array([len(s.route.pieces) for s in specs]),
        exit_lane=exit_lane, entry_offset=entry, init_s=col("s"), init_v=col("v"), init_d=col("d"),
    )
