"""Traffic light compliance (TLC, epdms-v2.md §4.2): the footprint must never touch a red light.

The official loop queries each step's occupancy map and zeroes a proposal at its first red-light
hit, with no exemption for a light already overlapped at t = 0 and no regard for
``collided_track_ids``. A bounding-box test (touching counts, like ``intersects``) keeps the
exact GEOS predicate for the few footprints near a red lane connector.
"""

from __future__ import annotations

import numpy as np
import shapely

from clear_data.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH
from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch
from clear_data.pdm.scoring.footprint import CENTER

REACH = float(np.hypot(EGO_HALF_LENGTH, EGO_HALF_WIDTH)) + 1e-6  # m, centre to corner, with rounding slack


def traffic_light_compliance(batch: SimulatedBatch) -> MetricResult:
    """TLC: 1 or 0 per proposal, with the first step touching a red light and that light's token."""
    coords, observation = batch.footprint.coords, batch.context.observation  # (N, T, 5, 2); red lights (T_obs ≥ T, R)
    N, T = coords.shape[:2]
    first = np.full(N, np.inf)
    token = np.full(N, -1, dtype=np.int64)
    if not len(observation.red_light_tokens):
        return MetricResult(np.ones(N), first, np.full(N, "", dtype=object))
    corners = coords[:, :, :CENTER]  # (N, T, 4, 2) ring FL RL RR FR
    cx, cy = coords[:, :, CENTER, 0], coords[:, :, CENTER, 1]  # (N, T)
    present = observation.red_light_present[:T]  # (T, R)
    for r, polygon in enumerate(observation.red_light_polygons):  # R red lane connectors, a handful
        x0, y0, x1, y1 = shapely.bounds(polygon)
        # broad phase on the centre (corners lie within EGO_RADIUS of it), then the corners' box
        near = present[None, :, r] & (cx >= x0 - REACH) & (cx <= x1 + REACH) & (cy >= y0 - REACH) & (cy <= y1 + REACH)
        n, t = np.nonzero(near)  # (K,)
        quads = corners[n, t]  # (K, 4, 2)
        lo, hi = quads.min(axis=1), quads.max(axis=1)
        box = (lo[:, 0] <= x1) & (hi[:, 0] >= x0) & (lo[:, 1] <= y1) & (hi[:, 1] >= y0)  # touching counts
        n, t, quads = n[box], t[box], quads[box]
        if not len(n):
            continue
        exact = shapely.from_wkb(shapely.to_wkb(polygon))  # a private copy to prepare
        shapely.prepare(exact)
        hit = shapely.intersects(exact, shapely.polygons(quads))  # (K,)
        n, t = n[hit], t[hit].astype(np.float64)
        earlier = t < first[n]  # a later light at the same step keeps the earlier column
        order = np.lexsort((-t, n))  # per proposal, the earliest step last: fancy assignment keeps it
        n, t, earlier = n[order], t[order], earlier[order]
        first[n[earlier]] = t[earlier]
        token[n[earlier]] = r
    names = np.append(observation.red_light_tokens.astype(object), "")
    return MetricResult(np.where(np.isfinite(first), 0.0, 1.0), first, names[token])
