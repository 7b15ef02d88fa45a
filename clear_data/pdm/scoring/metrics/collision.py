"""No at-fault collisions (NC, spec §10.1), batched over proposals × time × objects.

The official loop keeps, per proposal, a list of tokens already hit without fault and skips
them afterwards. A token's verdict therefore depends only on its *first* hit: at fault there
(score and time fixed, later hits can only repeat it) or ignored from then on. So every
(proposal, time, object) overlap is found at once (``SimulatedBatch.pairs``), the earliest per
(proposal, object) kept, and only those are classified.
"""

from __future__ import annotations

import numpy as np

from clear_data.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH, polygon_centroid
from clear_data.pdm.config import HEADING, VX, VY, X, Y
from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch
from clear_data.pdm.scoring.boxes import BEHIND_RAD, STOPPED_SPEED_MPS, first_per_group, relative_angle
from clear_data.pdm.scoring.footprint import FRONT_LEFT, FRONT_RIGHT
from clear_data.pdm.scoring.overlap import front_edge_intersects


def no_at_fault_collision(batch: SimulatedBatch) -> MetricResult:
    """NC: 1, 0.5 (static object) or 0 per proposal; step and token of the earliest at-fault hit."""
    states, ego, obs, boxes, areas = batch.states, batch.footprint, batch.context.observation, batch.boxes, batch.areas
    N = batch.num_proposals
    n, t, a = batch.pairs
    first = first_per_group((n, a), (t,))
    n, t, a = n[first], t[first], a[first]
    ego_speed = np.hypot(states[n, t, VX], states[n, t, VY])
    stopped_track = ~obs.is_agent[a] | (obs.unique_speed[a] <= STOPPED_SPEED_MPS)
    angle = relative_angle(states[n, t][:, [X, Y, HEADING]], polygon_centroid(boxes.corners[t, a]))
    front = front_edge_intersects(
        ego.cx[n, t], ego.cy[n, t], ego.cos[n, t], ego.sin[n, t], EGO_HALF_LENGTH, EGO_HALF_WIDTH,
        obs.x[t, a], obs.y[t, a], boxes.cos[t, a], boxes.sin[t, a], boxes.half_length[a], boxes.half_width[a],
        lambda k: (ego.coords[n[k], t[k]][:, [FRONT_LEFT, FRONT_RIGHT]], boxes.corners[t[k], a[k]]))
    moving = ~(ego_speed <= STOPPED_SPEED_MPS)
    active = moving & ~stopped_track
    rear = active & (angle > BEHIND_RAD)
    at_fault = (moving & stopped_track) | (active & ~rear & front) | (
        active & ~rear & ~front & (areas.multiple_lanes[n, t] | areas.non_drivable[n, t]))
    value = np.where(obs.is_agent[a], 0.0, 0.5)
    nc = np.ones(N)
    np.minimum.at(nc, n[at_fault], value[at_fault])
    step = np.full(N, np.inf)
    token = np.full(N, "", dtype=object)
    fn, ft, fa = n[at_fault], t[at_fault], a[at_fault]
    earliest = first_per_group((fn,), (ft, fa))  # earliest at-fault hit per proposal, first token on ties
    step[fn[earliest]] = ft[earliest]
    token[fn[earliest]] = obs.tokens[fa[earliest]]
    return MetricResult(nc, step, token)
