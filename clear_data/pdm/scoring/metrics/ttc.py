"""Time to collision within bound (TTC, spec §11.2), batched over proposals × time × look-ahead × objects.

The official loop runs t outer, look-ahead f inner, and ignores a token for a proposal after
its first non-violating event. As for NC, the verdict per (proposal, token) is decided by its
first event in (t, f) order; events at ego speeds below the stopped threshold are skipped
without ignoring the token.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import polygon_centroid
from clear_data.pdm.config import HEADING, VX, VY, X, Y
from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch
from clear_data.pdm.scoring.boxes import AHEAD_RAD, BEHIND_RAD, boxes_overlap, first_per_group, near_pairs, relative_angle

FUTURE_STEPS = (0, 3, 6, 9)  # np.arange(0, int(1.0 / 0.1), 3)


def time_to_collision(batch: SimulatedBatch, lookahead_within_horizon: bool = False) -> MetricResult:
    """TTC: 1 or 0 per proposal, with the step of the first violation.

    ``lookahead_within_horizon`` (v2): steps t stop at T − 1 − max look-ahead, so every queried
    map exists (t ≤ 31 for 41 maps); v1 evaluates all T steps against its 51 maps.
    """
    states, ego, obs, boxes = batch.states, batch.footprint, batch.context.observation, batch.boxes
    future_steps = FUTURE_STEPS
    N, T = states.shape[:2]
    T_eval = T - max(future_steps) if lookahead_within_horizon else T
    if T_eval - 1 + max(future_steps) >= obs.num_steps:
        raise ShapeError(f"TTC: step {T_eval - 1} + {max(future_steps)} needs {T_eval + max(future_steps)} maps, "
                         f"the observation has {obs.num_steps}")
    speed = np.hypot(states[..., VX], states[..., VY])  # (N, T)
    vx, vy = ego.cos * speed, ego.sin * speed  # (N, T) dxy_per_s (ego.cos = np.cos(heading))
    moving = speed >= batch.scorer.stopped_speed_threshold_mps
    movers = np.flatnonzero(moving[:, :T_eval].any(axis=1))  # proposals with any step to evaluate
    rows = slice(None) if len(movers) == N else movers
    A = obs.tokens.shape[0]

    # Only the first event per (proposal, object) in (t, f) order matters, so no overlap test is
    # needed for a candidate that an event already found precedes. limit[n, a] = last step still
    # worth testing: t0 − 1 after a look-ahead-0 hit at t0; t_f after a hit at t_f with a larger
    # look-ahead f (processed first: it reaches furthest and usually hits earliest).
    limit = np.full(N * A, T_eval - 1, dtype=np.int64)  # flat (N, A)
    events = []  # (n, t, f_index, a)
    for fi in [0] + sorted(range(1, len(future_steps)), key=lambda i: -future_steps[i]):
        f = future_steps[fi]
        if f == 0:
            n, t, a = batch.pairs
            sel = (t < T_eval) & np.take(moving, n * T + t)
            n, t, a = n[sel], t[sel], a[sel]
            np.minimum.at(limit, n * A + a, t - 1)
        else:
            delta_t = float(f) * batch.sampling.interval_s
            shift = (vx * delta_t, vy * delta_t)  # (N, T) each; rows ≥ T_eval unused
            ex = (ego.cx[rows, :T_eval] + shift[0][rows, :T_eval])
            ey = (ego.cy[rows, :T_eval] + shift[1][rows, :T_eval])
            valid = boxes.valid[f:f + T_eval]
            m, t, a = near_pairs(ex, ey, obs.x[f:f + T_eval], obs.y[f:f + T_eval], valid, boxes.reach)
            n = m if len(movers) == N else movers[m]
            sel = np.take(moving, n * T + t) & (t <= np.take(limit, n * A + a))
            n, t, a = n[sel], t[sel], a[sel]
            hit = boxes_overlap(ego, shift, obs, boxes, n, t, t + f, a)
            n, t, a = n[hit], t[hit], a[hit]
            np.minimum.at(limit, n * A + a, t)
        events.append((n, t, np.full(len(n), fi), a))
    n, t, fi, a = (np.concatenate(c) for c in zip(*events))
    first = first_per_group((n, a), (t, fi))
    n, t, fi, a = n[first], t[first], fi[first], a[first]
    j = t + np.asarray(future_steps, dtype=np.int64)[fi]
    angle = relative_angle(states[n, t][:, [X, Y, HEADING]], polygon_centroid(boxes.corners[j, a]))
    risky_area = batch.areas.multiple_lanes[n, t] | batch.areas.non_drivable[n, t] | batch.rear_axle_in_intersection[n, t]
    violation = (angle < AHEAD_RAD) | (risky_area & ~(angle > BEHIND_RAD))
    ttc = np.ones(N)
    ttc[n[violation]] = 0.0
    step = np.full(N, np.inf)
    np.minimum.at(step, n[violation], t[violation].astype(np.float64))
    return MetricResult(ttc, step)
