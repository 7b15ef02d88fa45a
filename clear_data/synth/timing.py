"""Per-log signal plans: the junctions on the ego's route are re-timed so that the ego meets them
as a logged driver mostly does — on green, now and then on a red about to end — instead of
waiting out most of a 20 s log at a random red.

The GeoPackage carries no signal timing (only the logs' per-frame light states do), so each log may
run its own junction offsets: a log is another time of day, and a coordinated corridor ("green
wave") along the ego's way is what real signal plans do. Only a junction's offset moves; its
phases, their order and durations stay, so movements that are green together still never cross
and every vehicle still obeys every light.

Arrival times come from the ego driving alone; traffic ahead delays it by a few seconds, which the
long greens of the plans absorb (the ego is timed into the first part of its green).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from clear_data.synth.lanenet import LaneNet
from clear_data.synth.params import SynthParams
from clear_data.synth.traffic import STOP_MARGIN, Fleet, Trace, free_flow

B_STOP, A_GO = 1.8, 1.2  # m/s², the ego's usual braking to a stop line and pulling away (delay estimate)


@dataclass(frozen=True)
class Arrival:
    piece: int  # connector the ego's route takes through the junction
    junction: int
    t: float  # s, sim clock: the ego's front bumper reaches the stop point
    v: float  # m/s then
    lane_change: bool  # the ego changes lanes on the road before it (a queue there would hold it up)


def ego_arrivals(net: LaneNet, fleet: Fleet, trace: Trace, t0: float, dt: float) -> list[Arrival]:
    """The junctions the ego (vehicle 0) reaches in ``trace``, in route order."""
    k, s, v = trace.route_pos[:, 0], trace.s[:, 0], trace.v[:, 0]  # (T,)
    route, front = fleet.route[0], float(fleet.front[0])
    start_lane = int(np.argmin(np.abs(net.lane_offsets_padded[route[0]] - fleet.init_d[0])))
    out = []
    for r in range(1, int(fleet.route_len[0]), 2):  # route pieces alternate roadblock, connector
        reached = (k >= r) | ((k == r - 1) & (s + front >= net.length[route[r - 1]] - STOP_MARGIN))
        if not reached.any():
            break
        i = int(np.argmax(reached))
        entry = start_lane if r == 1 else int(net.to_index[route[r - 2]])
        if i > 0:  # already past the stop point at the start: nothing to time
            out.append(Arrival(int(route[r]), int(net.intersection[route[r]]), t0 + i * dt, float(v[i]),
                               entry != int(net.from_index[route[r]])))
    return out


def ego_signal_plan(net: LaneNet, arrivals: list[Arrival], rng, params: SynthParams, t_end: float,
                    hold: bool = False) -> LaneNet:
    """``net`` with the offsets of the junctions in ``arrivals`` moved so the ego meets green (a red with a
    short wait left, with probability ``params.ego_red_p``, where that stop falls inside the log — sim clock
    0 … ``t_end`` — and the ego need not change lanes before it). ``hold``: the first junction stays red
    until just after the log (the ego waits at it throughout)."""
    sig_offset, walk_offset = net.sig_offset.copy(), net.walk_offset.copy()
    delay, done = 0.0, set()
    for a in arrivals:
        if a.junction in done:
            continue
        t = a.t + delay
        cycle, start = float(net.sig_cycle[a.piece]), float(net.sig_start[a.piece])
        green = float(net.sig_green_end[a.piece]) - start
        if hold and not done:  # green just after the log (its red outlasts a log: ego._waiting_start)
            t, target = t_end, start - float(rng.uniform(*params.ego_wait_green))
            delay = t_end + params.ego_wait_green[1] - a.t
        elif (rng.random() < params.ego_red_p and not a.lane_change
              and params.ego_red_window[0] <= t <= t_end - params.ego_red_window[1]):
            wait = float(rng.uniform(*params.ego_red_wait))
            target = start - wait
            delay += wait + a.v / (2 * B_STOP) + a.v / (2 * A_GO)  # stopping and pulling away lose about this much
        else:
            lo = min(params.ego_green_entry[0], green / 3)
            hi = max(green * params.ego_green_entry[1], lo)
            target = start + float(rng.uniform(lo, hi))
        offset = (target - t) % cycle
        sig_offset[net.intersection == a.junction] = offset
        walk_offset[net.walk_junction == a.junction] = offset
        done.add(a.junction)
    return dataclasses.replace(net, sig_offset=sig_offset, walk_offset=walk_offset)


def plan_log_signals(net: LaneNet, fleet: Fleet, t0: float, steps: int, dt: float, rng, params: SynthParams,
                     t_end: float, hold: bool = False) -> LaneNet:
    """The signal plan of one log, fitted to the ego's arrivals when driving alone."""
    trace = free_flow(net, fleet.take([0]), t0, steps, dt)
    return ego_signal_plan(net, ego_arrivals(net, fleet, trace, t0, dt), rng, params, t_end, hold)
