"""Vehicle simulation on the lane net: IDM car following, signals, conflict and crosswalk yielding,
gap-accepted lane changes, at 10 Hz, vectorised over vehicles.

Each vehicle moves along its route of pieces in (station s, lateral offset d) coordinates. A
leader is any vehicle ahead on the same roadblock that overlaps laterally, or on a connector
leaving / entering the same lane. Vehicles stop for red, for amber when they can stop, before a
connector whose conflicting connectors are occupied, and before a crosswalk with pedestrians.
The ego is vehicle 0 with gentler, jerk-limited settings so its log scores as a careful driver.
:func:`free_flow` drives every vehicle alone: the arrival times per-log signal plans are fitted to.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from clear_data.synth.curves import smootherstep, smootherstep_slope
from clear_data.synth.lanenet import LaneNet

EGO, CAR, CYCLIST, OBSTACLE = 0, 1, 2, 3
AHEAD = 4  # route pieces looked at ahead of the current one (inclusive)
LOOK = np.linspace(0.0, 60.0, 7)  # m, stations sampled ahead for curvature speed caps
B_CURVE = 1.5  # m/s², braking assumed when slowing for a bend ahead
STOP_MARGIN = 1.0  # m between the front bumper and a stop point


@dataclass(frozen=True)
class Fleet:
    """N vehicles (the ego first), their dimensions, driver settings and routes."""

    kind: np.ndarray  # (N,) EGO | CAR | CYCLIST | OBSTACLE (never moves)
    length: np.ndarray  # (N,) m
    width: np.ndarray
    height: np.ndarray
    front: np.ndarray  # (N,) reference point → front bumper (ego: rear axle reference)
    rear: np.ndarray  # (N,) reference point → rear bumper
    speed_factor: np.ndarray  # (N,) wanted fraction of the speed limit
    a_max: np.ndarray  # (N,) m/s²
    b_comf: np.ndarray
    b_max: np.ndarray
    jerk: np.ndarray  # (N,) m/s³
    headway: np.ndarray  # (N,) s
    gap0: np.ndarray  # (N,) m
    lat_acc: np.ndarray  # (N,) m/s² allowed in bends
    overtakes: np.ndarray  # (N,) bool, may change lanes to pass slow vehicles
    lc_start: np.ndarray  # (N,) m before a road's end from which a lane change its route needs starts (inf: at once)
    route: np.ndarray  # (N, R) piece ids, -1 padded
    route_len: np.ndarray  # (N,)
    exit_lane: np.ndarray  # (N, R) lane index needed at the end of a road piece (-1: any)
    entry_offset: np.ndarray  # (N, R) lateral offset a road piece is entered at
    init_s: np.ndarray  # (N,) station on route[:, 0]
    init_v: np.ndarray
    init_d: np.ndarray

    @property
    def n(self) -> int:
        return len(self.kind)

    def take(self, rows) -> Fleet:
        """The vehicles ``rows`` alone (every per-vehicle array indexed)."""
        return Fleet(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})


@dataclass(frozen=True)
class Trace:
    """State per step (T) and vehicle (N)."""

    route_pos: np.ndarray  # (T, N) index into the route
    piece: np.ndarray  # (T, N)
    s: np.ndarray  # (T, N)
    d: np.ndarray  # (T, N)
    slope: np.ndarray  # (T, N) dd/ds during lane changes
    v: np.ndarray  # (T, N)
    a: np.ndarray  # (T, N)
    active: np.ndarray  # (T, N) bool


def _ahead(net: LaneNet, fleet: Fleet, k, s, d):
    """Pieces (N, M), distance from the reference point to each piece start (N, M), lateral (N, M)."""
    idx = k[:, None] + np.arange(AHEAD)
    ok = idx < fleet.route_len[:, None]
    rows = np.arange(fleet.n)[:, None]
    idx_c = np.minimum(idx, fleet.route.shape[1] - 1)
    pieces = np.where(ok, fleet.route[rows, idx_c], -1)
    lengths = np.where(ok, net.length[np.maximum(pieces, 0)], 0.0)
    off = np.concatenate([-s[:, None], -s[:, None] + np.cumsum(lengths[:, :-1], axis=1)], axis=1)
    lat = np.where(ok, fleet.entry_offset[rows, idx_c], 0.0)
    lat[:, 0] = d
    return pieces, off, lat, lengths


def _leaders(net: LaneNet, fleet: Fleet, pieces, off, lat, lengths, s, d, alive, changing):
    """Gap to and index of the nearest vehicle ahead of each vehicle (inf / -1 when none).

    A vehicle changing lanes is yawed, so its corners reach further sideways: it and vehicles
    near it get a wider lateral overlap margin.
    """
    key = pieces[:, 0]  # (N,)
    kp = np.maximum(key, 0)
    pp = np.maximum(pieces, 0)
    conn_i = net.is_conn[pp] & (pieces >= 0)  # (N, M)
    conn_j = net.is_conn[kp] & alive  # (N,)
    road_same = (pieces[:, :, None] == key[None, None, :]) & ~conn_i[:, :, None] & alive[None, None, :]
    margin = 0.25 + 0.7 * (changing[:, None, None] | changing[None, None, :])
    half = (fleet.width[:, None, None] + fleet.width[None, None, :]) / 2 + margin
    road_same &= np.abs(lat[:, :, None] - d[None, None, :]) < half
    dist = np.where(road_same, off[:, :, None] + s[None, None, :], np.inf)
    start = conn_i[:, :, None] & conn_j[None, None, :] & (net.start_group[pp][:, :, None] == net.start_group[kp][None, None, :])
    dist = np.minimum(dist, np.where(start, off[:, :, None] + s[None, None, :], np.inf))
    end = conn_i[:, :, None] & conn_j[None, None, :] & (net.end_group[pp][:, :, None] == net.end_group[kp][None, None, :])
    remaining = net.length[kp] - s
    dist = np.minimum(dist, np.where(end, (off + lengths)[:, :, None] - remaining[None, None, :], np.inf))
    n = fleet.n
    dist[np.arange(n), :, np.arange(n)] = np.inf
    dist = np.where(dist > 0.01, dist, np.inf).min(axis=1)  # (N, N)
    j = np.argmin(dist, axis=1)
    gap = dist[np.arange(n), j] - fleet.front - fleet.rear[j]
    return np.where(np.isfinite(gap), gap, np.inf), np.where(np.isfinite(gap), j, -1)


def _idm(v, v0, gap, v_lead, fleet: Fleet, gap0, headway):
    s_star = gap0 + np.maximum(0.0, v * headway + v * (v - v_lead) / (2 * np.sqrt(fleet.a_max * fleet.b_comf)))
    inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.05)) ** 2, 0.0)
    return fleet.a_max * (1 - (v / np.maximum(v0, 0.1)) ** 4 - inter)


def _free_speed(net: LaneNet, fleet: Fleet, pieces, off, lengths):
    """Speed wanted now so that every bend and speed limit within LOOK metres can be met."""
    x = LOOK[None, :]  # (1, Q)
    m = np.minimum((off[:, None, :] <= x[:, :, None]).sum(axis=2) - 1, AHEAD - 1)  # (N, Q); off[:, 0] <= 0
    rows = np.arange(fleet.n)[:, None]
    piece = pieces[rows, m]
    st = x - off[rows, m]
    valid = piece >= 0
    pc = np.maximum(piece, 0)
    _, _, kappa = net.sample(pc, np.minimum(st, net.length[pc]))
    bend = np.sqrt(fleet.lat_acc[:, None] / np.maximum(np.abs(kappa), 1e-6))
    cap = np.minimum(fleet.speed_factor[:, None] * net.limit[pc], bend)
    cap = np.where(valid, cap, 0.0)  # the route ends: stop there
    v0 = np.min(np.sqrt(cap**2 + 2 * B_CURVE * x), axis=1)
    # whole connectors ahead: their sharpest point, from their start (short turns fall between samples)
    pp = np.maximum(pieces, 0)
    piece_cap = np.sqrt(fleet.lat_acc[:, None] / np.maximum(net.kappa_max[pp], 1e-6))
    piece_cap = np.where((pieces >= 0) & net.is_conn[pp], piece_cap, np.inf)
    return np.minimum(v0, np.min(np.sqrt(piece_cap**2 + 2 * B_CURVE * np.maximum(off, 0.0)), axis=1))


@dataclass
class _State:
    """Mutable per-vehicle simulation state (N,) arrays; internal to ``simulate``."""

    k: np.ndarray  # route position
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    d: np.ndarray
    slope: np.ndarray
    lc: np.ndarray  # lane change in progress
    lc_from: np.ndarray
    lc_to: np.ndarray
    tau: np.ndarray  # lane-change progress 0 … 1
    lc_len: np.ndarray
    committed: np.ndarray  # decided to go through the current amber
    alive: np.ndarray


def _signal_stops(net: LaneNet, fleet: Fleet, st: _State, t: float, pieces, off, lead, v_lead):
    """Gap to the stop point before the next connector when it must not be entered (inf otherwise), and the
    distance each vehicle needs to stop for a sudden reason."""
    v, a = st.v, st.a
    ego = fleet.kind == EGO
    on_road = ~net.is_conn[np.maximum(pieces[:, 0], 0)]
    nxt = np.maximum(pieces[:, 1], 0)
    has_next = (pieces[:, 1] >= 0) & on_road
    dist_stop = off[:, 1] - fleet.front - STOP_MARGIN
    may_enter, amber, amber_left = net.lights(t)
    occupied = np.zeros(net.n_pieces, dtype=bool)
    occupied[pieces[st.alive & (fleet.kind != OBSTACLE), 0]] = True
    # distance to stop for a sudden reason: agents brake up to 4 m/s² at once; the ego at 2.5 m/s² (3.5 for
    # amber) after ramping its deceleration up at its jerk limit (about half the ramp time is lost)
    ramp = np.where(ego, v * np.maximum(a + 2.5, 0.0) / (2 * fleet.jerk), 0.0)
    stop_dist = ramp + v**2 / (2 * np.where(ego, 2.5, 4.0))
    brake_ok = dist_stop >= ramp + v**2 / (2 * np.where(ego, 3.5, 3.0))
    # the ego keeps going through amber only if it leaves the intersection before red, or cannot stop even
    # braking hard (b_max, faster ramp); creeping vehicles always stop
    hard_ramp = v * np.maximum(a + fleet.b_max, 0.0) / (2 * 3 * fleet.jerk)
    can_stop = dist_stop >= hard_ramp + v**2 / (2 * fleet.b_max)
    clear_time = (off[:, 1] + net.length[nxt] + fleet.rear) / np.maximum(v, 1.0)
    go_amber = np.where(ego, (clear_time < amber_left[nxt]) | ~can_stop, ~brake_ok)
    go_amber &= (v > 3.0) | (dist_stop < -STOP_MARGIN)
    st.committed |= has_next & amber[nxt] & go_amber
    stop_light = has_next & ~st.committed & (~may_enter[nxt] | amber[nxt])
    blocked = (net.conflict[nxt] & occupied[None, :]).any(axis=1) & has_next & (dist_stop >= stop_dist)
    # the ego does not follow a slow vehicle into the intersection (it would sit there when the light changes)
    lead_piece = np.where(lead >= 0, pieces[np.maximum(lead, 0), 0], -2)
    lead_in_box = (lead_piece == pieces[:, 1]) | ((lead_piece == pieces[:, 2]) & (st.s[np.maximum(lead, 0)] < 12.0))
    box = ego & has_next & lead_in_box & (v_lead < 3.0) & (dist_stop >= stop_dist)
    return np.where(stop_light | blocked | box, dist_stop, np.inf), stop_dist


def _crosswalk_stops(net: LaneNet, fleet: Fleet, st: _State, crowd, t: float, dt: float, pieces, off, stop_dist):
    """Advance the crowd; gap to the stop point before a crosswalk in use on the current / next connector."""
    if not len(net.cross_piece):
        crowd.step(t, dt, net.walk(t), np.zeros(len(net.walk_cycle), dtype=bool))
        return np.full(fleet.n, np.inf)
    v = st.v
    m_x = np.where(pieces[:, :2, None] == net.cross_piece[None, None, :], np.arange(2)[None, :, None], 9).min(axis=1)
    on_x = m_x < 2  # (N, X)
    dist_x = off[np.arange(fleet.n)[:, None], np.minimum(m_x, 1)] + net.cross_s_in[None, :] - fleet.front[:, None]
    # in the zone, or already on the connector and not past the crossing: pedestrians let them pass
    past = dist_x < -(net.cross_s_out - net.cross_s_in)[None, :] - fleet.length[:, None]
    inside = on_x & ~past & ((dist_x <= 0) | (m_x == 0))
    unstoppable = on_x & (dist_x > 0) & (dist_x < stop_dist[:, None] + 0.5) & (v[:, None] > 1.0)
    within = (inside | unstoppable) & st.alive[:, None] & (fleet.kind != OBSTACLE)[:, None]
    committed_walk = np.zeros(len(net.walk_cycle), dtype=bool)
    np.logical_or.at(committed_walk, net.cross_walk, within.any(axis=0))
    busy = crowd.step(t, dt, net.walk(t), committed_walk)  # (W,) crosswalks in use
    yield_x = on_x & busy[net.cross_walk][None, :] & (dist_x > 0) & (dist_x >= stop_dist[:, None] - 0.5)
    return np.where(yield_x, dist_x - STOP_MARGIN, np.inf).min(axis=1, initial=np.inf)


def _start_lane_changes(net: LaneNet, fleet: Fleet, st: _State, want, pieces, cur_lane, need, pending, remaining):
    """Begin the lane changes whose gap is accepted (few candidates a step: a loop over them)."""
    for i in np.flatnonzero(want):
        target = _target_lane(net, fleet, i, pieces[i, 0], cur_lane[i], need[i], pending[i], remaining[i])
        if target < 0:
            continue
        # the ego changes lanes in about 4 s (≤ ~11° off the lane, ≤ ~1.4 m/s² sideways): brisk enough to show as
        # a lane change within a 4 s future, gentle enough for a tracker replaying its poses not to overshoot
        v = st.v[i]
        length = float(max(35.0, 4.0 * v) if fleet.kind[i] == EGO else np.clip(4.0 * v, 25.0, 50.0))
        if remaining[i] - fleet.front[i] < length + 5.0:
            if not pending[i]:
                continue
            length = max(30.0 if fleet.kind[i] == EGO else 12.0, remaining[i] - fleet.front[i] - 8.0)
            if remaining[i] < length + 1.0:  # could not finish before the road ends
                continue
        o_t = net.lane_offsets[pieces[i, 0], target]
        if _gap_ok(net, fleet, i, pieces, st.s, st.d, st.v, st.alive, o_t, length):
            st.lc[i], st.lc_from[i], st.lc_to[i], st.tau[i], st.lc_len[i] = True, st.d[i], o_t, 0.0, length


def simulate(net: LaneNet, fleet: Fleet, t0: float, steps: int, dt: float, crowd=None) -> Trace:
    """Run ``steps`` steps from time t0 (s). ``crowd``: pedestrians (yielded to), or None."""
    n = fleet.n
    zeros = lambda dtype=np.float64: np.zeros(n, dtype=dtype)  # noqa: E731
    st = _State(k=zeros(np.int64), s=np.array(fleet.init_s, dtype=np.float64), v=np.array(fleet.init_v, dtype=np.float64),
                a=zeros(), d=np.array(fleet.init_d, dtype=np.float64), slope=zeros(), lc=zeros(bool), lc_from=zeros(),
                lc_to=zeros(), tau=zeros(), lc_len=np.ones(n), committed=zeros(bool), alive=np.ones(n, dtype=bool))
    moving = fleet.kind != OBSTACLE
    rec = {name: np.zeros((steps, n)) for name in ("s", "d", "slope", "v", "a")}
    rec_k = np.zeros((steps, n), dtype=np.int64)
    rec_piece = np.zeros((steps, n), dtype=np.int64)
    rec_alive = np.zeros((steps, n), dtype=bool)
    rows = np.arange(n)
    for step in range(steps):
        t = t0 + step * dt
        pieces, off, lat, lengths = _ahead(net, fleet, st.k, st.s, st.d)
        rec_k[step], rec_piece[step], rec_alive[step] = st.k, pieces[:, 0], st.alive
        for name in rec:
            rec[name][step] = getattr(st, name)
        gap, lead = _leaders(net, fleet, pieces, off, lat, lengths, st.s, st.d, st.alive, st.lc)
        v, a = st.v, st.a
        v_lead = np.where(lead >= 0, v[np.maximum(lead, 0)], 0.0)
        v0 = _free_speed(net, fleet, pieces, off, lengths)

        # stop points: signals, occupied conflicting connectors, crosswalks in use, pending lane changes
        stop_gap, stop_dist = _signal_stops(net, fleet, st, t, pieces, off, lead, v_lead)
        if crowd is not None:
            stop_gap = np.minimum(stop_gap, _crosswalk_stops(net, fleet, st, crowd, t, dt, pieces, off, stop_dist))
        on_road = ~net.is_conn[np.maximum(pieces[:, 0], 0)]
        blk = np.minimum(np.maximum(pieces[:, 0], 0), net.n_blocks - 1)
        cur_lane = np.argmin(np.abs(net.lane_offsets_padded[blk] - st.d[:, None]), axis=1)
        need = fleet.exit_lane[rows, np.minimum(st.k, fleet.route.shape[1] - 1)]
        remaining = lengths[:, 0] - st.s
        pending = on_road & (need >= 0) & (cur_lane != need) & ~st.lc & moving & (remaining <= fleet.lc_start)
        wait_at = np.where(fleet.kind == EGO, 40.0, 25.0)  # m before the road end to wait for a lane-change gap
        to_wait = remaining - fleet.front - wait_at
        waits = pending & (to_wait <= v**2 / (2 * fleet.b_comf) + v)  # keeps looking for a gap until it must brake
        stop_gap = np.where(waits, np.minimum(stop_gap, to_wait), stop_gap)

        # longitudinal control; stop points need no time headway: IDM's braking term alone stops at about b_comf
        acc = np.minimum(_idm(v, v0, gap, v_lead, fleet, fleet.gap0, fleet.headway),
                         _idm(v, v0, stop_gap, 0.0, fleet, 0.5, 0.0))
        urgent = acc < -1.5 * fleet.b_comf
        jerk = np.where(urgent, 3 * fleet.jerk, fleet.jerk) * dt
        acc = np.minimum(np.maximum(np.minimum(np.maximum(acc, a - jerk), a + jerk), -fleet.b_max), fleet.a_max)
        acc = np.where(moving & st.alive, acc, 0.0)
        v_new = v + acc * dt
        ds = np.where(v_new >= 0, (v + v_new) / 2 * dt, v**2 / (2 * np.maximum(-acc, 1e-6)))
        v_new = np.maximum(v_new, 0.0)
        room = np.where(lead >= 0, gap - 0.3 + v_lead * dt, np.inf)
        room = np.where(pending, np.minimum(room, remaining - 0.01), room)  # never leave a road in the wrong lane
        clamp = ds > np.maximum(room, 0.0)
        ds = np.where(clamp, np.maximum(room, 0.0), ds)
        v_new = np.where(clamp, np.minimum(v_new, v_lead), v_new)
        acc = np.where(moving & st.alive, (v_new - v) / dt, 0.0)

        # lane changes in progress, then new ones
        lc = st.lc
        st.tau = np.where(lc, st.tau + ds / st.lc_len, st.tau)
        done = lc & (st.tau >= 1.0)
        st.d = np.where(lc, st.lc_from + (st.lc_to - st.lc_from) * smootherstep(st.tau), st.d)
        st.slope = np.where(lc & ~done, (st.lc_to - st.lc_from) * smootherstep_slope(st.tau) / st.lc_len, 0.0)
        st.lc = lc & ~done
        same_road = pieces[np.maximum(lead, 0), 0] == pieces[:, 0]
        slow_lead = (lead >= 0) & (gap < 40) & (v_lead < 0.6 * v0) & fleet.overtakes & same_road
        want = on_road & moving & st.alive & ~st.lc & (pending | slow_lead) & ((rows + step) % 3 == 0)  # every 0.3 s
        _start_lane_changes(net, fleet, st, want, pieces, cur_lane, need, pending, remaining)

        # advance along the route
        s = st.s + ds
        st.v, st.a = v_new, acc
        over = st.alive & moving & (s >= lengths[:, 0]) & (pieces[:, 0] >= 0)
        st.s = np.where(over, s - lengths[:, 0], s)
        st.k = np.where(over, st.k + 1, st.k)
        st.alive &= st.k < fleet.route_len
        kc = np.minimum(st.k, fleet.route.shape[1] - 1)
        st.d = np.where(over, fleet.entry_offset[rows, kc], st.d)
        st.slope = np.where(over, 0.0, st.slope)
        st.lc &= ~over
        st.committed &= ~over
    return Trace(rec_k, rec_piece, rec["s"], rec["d"], rec["slope"], rec["v"], rec["a"], rec_alive)


def _target_lane(net: LaneNet, fleet: Fleet, i: int, piece: int, cur: int, need: int, pending: bool, remaining: float) -> int:
    count = int(net.lane_count[piece])
    if pending:
        return cur + int(np.sign(need - cur))
    if fleet.kind[i] == CYCLIST or remaining < 120.0:
        return -1
    for target in (cur - 1, cur + 1):  # pass on the inner side first, then the other
        if 0 <= target < count and (need < 0 or abs(target - need) * 60.0 + 120.0 < remaining):
            return target
    return -1


def _gap_ok(net: LaneNet, fleet: Fleet, i: int, pieces, s, d, v, alive, o_t: float, length: float) -> bool:
    """Gap acceptance in the target lane: room ahead and behind, scaled by speeds (stricter for the ego);
    behind a slow vehicle, room to finish most of the manoeuvre."""
    same = (pieces[:, 0] == pieces[i, 0]) & alive
    same[i] = False
    overlap = np.abs(d - o_t) < (fleet.width[i] + fleet.width) / 2 + 0.3
    entering = alive & net.is_conn[np.maximum(pieces[:, 0], 0)] & (net.to_block[np.maximum(pieces[:, 0], 0)] == pieces[i, 0])
    entering &= np.abs(net.lane_offsets[pieces[i, 0], np.maximum(net.to_index[np.maximum(pieces[:, 0], 0)], 0)] - o_t) < 0.5
    pos = np.where(entering, s - net.length[np.maximum(pieces[:, 0], 0)], s)
    cand = (same & overlap) | entering
    scale = 1.3 if fleet.kind[i] == EGO else 1.0
    ahead = cand & (pos >= s[i])
    behind = cand & (pos < s[i])
    gap_a = pos - s[i] - fleet.front[i] - fleet.rear
    gap_b = s[i] - pos - fleet.rear[i] - fleet.front
    need_a = scale * np.maximum(4.0, 0.6 * v[i] + 1.5 * (v[i] - v))
    need_a = np.where(v < 2.0, np.maximum(need_a, 0.8 * length), need_a)
    # a slow ego waiting to merge takes a gap in front of slow traffic (which then gives way), as drivers do
    closing = 0.5 if fleet.kind[i] == EGO and v[i] < 3.0 else 2.0
    need_b = scale * np.maximum(5.0, 1.0 * v + closing * (v - v[i]))
    return bool(np.all(gap_a[ahead] >= need_a[ahead]) and np.all(gap_b[behind] >= need_b[behind]))


def free_flow(net: LaneNet, fleet: Fleet, t0: float, steps: int, dt: float) -> Trace:
    """Each vehicle alone on the net with every light green: the fastest it can follow its route under its
    speed and bend caps (no leaders, no lane changes). Signal plans are fitted to these arrival times."""
    n = fleet.n
    k = np.zeros(n, dtype=np.int64)
    s, v, d = (np.array(x, dtype=np.float64) for x in (fleet.init_s, fleet.init_v, fleet.init_d))
    a = np.zeros(n)
    alive = np.ones(n, dtype=bool)
    rec = {name: np.zeros((steps, n)) for name in ("s", "v", "a")}
    rec_k, rec_piece = np.zeros((steps, n), dtype=np.int64), np.zeros((steps, n), dtype=np.int64)
    rec_alive = np.zeros((steps, n), dtype=bool)
    moving = fleet.kind != OBSTACLE
    no_gap = np.full(n, np.inf)
    for step in range(steps):
        pieces, off, _, lengths = _ahead(net, fleet, k, s, d)
        rec_k[step], rec_piece[step], rec_alive[step] = k, pieces[:, 0], alive
        rec["s"][step], rec["v"][step], rec["a"][step] = s, v, a
        v0 = _free_speed(net, fleet, pieces, off, lengths)
        acc = _idm(v, v0, no_gap, 0.0, fleet, fleet.gap0, fleet.headway)
        jerk = np.where(acc < -1.5 * fleet.b_comf, 3 * fleet.jerk, fleet.jerk) * dt
        acc = np.minimum(np.maximum(np.minimum(np.maximum(acc, a - jerk), a + jerk), -fleet.b_max), fleet.a_max)
        acc = np.where(moving & alive, acc, 0.0)
        v_new = np.maximum(v + acc * dt, 0.0)
        s_new = s + (v + v_new) / 2 * dt
        a, v = (v_new - v) / dt, v_new
        over = alive & moving & (s_new >= lengths[:, 0]) & (pieces[:, 0] >= 0)
        s = np.where(over, s_new - lengths[:, 0], s_new)
        k = np.where(over, k + 1, k)
        alive &= k < fleet.route_len
        d = np.where(over, fleet.entry_offset[np.arange(n), np.minimum(k, fleet.route.shape[1] - 1)], d)
    zero = np.zeros((steps, n))
    return Trace(rec_k, rec_piece, rec["s"], zero, zero, rec["v"], rec["a"], rec_alive)
