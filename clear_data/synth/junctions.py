"""Signalled intersections: lane connectors, lane-group connectors, stop lines, crosswalks, signal plans.

Movements per approach: straight (kerb-aligned lane pairs), the near turn from the kerb lane and
the far turn (across oncoming traffic) from the centre-most lane; no U-turns. The signal runs,
per axis of opposite arms, a "straight + near turn" phase and a protected far-turn phase, each
followed by amber and all-red, so movements that are green together never cross. Pedestrians
cross an arm while the other axis has its straight phase; near-turning vehicles yield to them.
The intersection polygon covers every connector's swept area, so a vehicle on a connector is
always inside roadblock or intersection polygons (PDM drivable area).
"""

from __future__ import annotations

import numpy as np
import shapely

from clear_data.synth.curves import offset_polygon, quintic, resample, unit
from clear_data.synth.network import Arm, Junction, Network
from clear_data.synth.params import TURN_LEFT, TURN_RIGHT, TURN_STRAIGHT, SynthParams
from clear_data.synth.records import (
    Boundary,
    Connector,
    Crossing,
    Crosswalk,
    FidCounter,
    Intersection,
    Roadblock,
    RoadblockConnector,
    Signal,
    StopPolygon,
)
from clear_data.synth.roads import chain_extents

BOUNDARY_CONNECTOR = 1  # boundary_type_fid of connector boundaries (as the conformance maps)
TURN_DESIGN_LAT_ACC = 2.5  # m/s²: turning connectors are posted at sqrt(this / sharpest curvature)


def _blocks_at(arm: Arm) -> tuple[int, int]:
    """(incoming, outgoing) roadblock index of an arm: chain c owns blocks 2c (a→b) and 2c+1 (b→a)."""
    fwd, bwd = 2 * arm.chain, 2 * arm.chain + 1
    return (bwd, fwd) if arm.at_start else (fwd, bwd)


def _axes(junction: Junction) -> list[int]:
    """Axis id per arm: roughly opposite arms share one."""
    n = len(junction.arms)
    axis = [-1] * n
    count = 0
    for i in range(n):
        if axis[i] >= 0:
            continue
        axis[i] = count
        for j in range(i + 1, n):
            diff = junction.arms[i].angle - junction.arms[j].angle - np.pi
            if axis[j] < 0 and abs(np.arctan2(np.sin(diff), np.cos(diff))) < np.deg2rad(30):
                axis[j] = count
                break
        count += 1
    return axis


def _lane_pairs(kind: str, n_in: int, n_out: int, left_hand: bool) -> list[tuple[int, int]]:
    kerb_in, kerb_out = (0, 0) if left_hand else (n_in - 1, n_out - 1)
    centre_in, centre_out = (n_in - 1, n_out - 1) if left_hand else (0, 0)
    step = 1 if left_hand else -1
    if kind == "near":
        return [(kerb_in, kerb_out)]
    if kind == "far":
        return [(centre_in, centre_out)]
    return [(kerb_in + step * k, kerb_out + step * k) for k in range(min(n_in, n_out))]


def _signal(rng, params: SynthParams, kinds: list[str]) -> Signal:
    start, green_end, amber_end, t = [], [], [], 0.0
    for kind in kinds:
        green = rng.uniform(*(params.green_straight if kind == "main" else params.green_far_turn))
        start.append(t)
        green_end.append(t + green)
        amber_end.append(t + green + params.amber)
        t += green + params.amber + params.all_red
    return Signal(t, float(rng.uniform(0, t)), np.array(start), np.array(green_end), np.array(amber_end))


def _crossings(ref, width: float, crosswalks: list[Crosswalk], indices: list[int]) -> tuple[Crossing, ...]:
    line = shapely.LineString(ref.xy)
    out = []
    for k in indices:
        hit = line.intersection(crosswalks[k].polygon.buffer(width / 2 + 0.3))
        if hit.is_empty:
            continue
        s = line.project(shapely.points(shapely.get_coordinates(hit)))
        out.append(Crossing(k, float(s.min()), float(s.max())))
    return tuple(out)


def build_junction(net: Network, j: int, blocks: list[Roadblock], rng, params: SynthParams, fid: FidCounter,
                   boundaries: list[Boundary], crosswalks: list[Crosswalk], stops: list[StopPolygon],
                   connectors: list[Connector], block_connectors: list[RoadblockConnector]) -> Intersection:
    junction = net.junctions[j]
    lh = net.left_hand
    isect_fid = fid()
    axis = _axes(junction)
    n_axes = max(axis) + 1
    # stop polygons for every approach lane, crosswalks for every arm
    stop_fid: dict[tuple[int, int], int] = {}
    arm_crosswalk = []
    for arm in junction.arms:
        b_in, _ = _blocks_at(arm)
        ref_in = blocks[b_in].ref
        for lane in blocks[b_in].lanes:
            s = np.array([ref_in.length - 1.5, ref_in.length + 0.4])
            ring = np.concatenate([ref_in.offset(np.full(2, lane.edges[0]), s),
                                   ref_in.offset(np.full(2, lane.edges[1]), s[::-1])])
            stop_fid[(b_in, lane.index)] = fid()
            stops.append(StopPolygon(stop_fid[(b_in, lane.index)], lane.fid, shapely.Polygon(ring)))
        chain = net.chains[arm.chain]
        left, right = chain_extents(chain, lh)
        lo, hi = params.crosswalk
        s_band = np.array([-hi, -lo]) if arm.at_start else chain.ref.length + np.array([lo, hi])
        ring = np.concatenate([chain.ref.offset(np.full(2, left + 0.5), s_band),
                               chain.ref.offset(np.full(2, right - 0.5), s_band[::-1])])
        s_mid = np.full(2, s_band.mean())
        ends = chain.ref.offset(np.array([right - chain.sidewalk / 2, left + chain.sidewalk / 2]), s_mid)
        arm_crosswalk.append(len(crosswalks))
        crosswalks.append(Crosswalk(fid(), j, -1, shapely.Polygon(ring), ends, arm.chain, arm.at_start, float(s_mid[0])))

    # movements grouped into phases: per axis "main" (straight + near turn), then "far" if any
    pending, needed = [], {(a, "main") for a in range(n_axes)}
    for i, arm_i in enumerate(junction.arms):
        b_in, _ = _blocks_at(arm_i)
        for o, arm_o in enumerate(junction.arms):
            if o == i:
                continue
            _, b_out = _blocks_at(arm_o)
            h_in, h_out = blocks[b_in].ref.heading[-1], blocks[b_out].ref.heading[0]
            delta = float(np.arctan2(np.sin(h_out - h_in), np.cos(h_out - h_in)))
            if abs(delta) > np.deg2rad(150):
                continue
            if abs(delta) < np.deg2rad(40):
                kind, turn = "straight", TURN_STRAIGHT
            else:
                turn = TURN_LEFT if delta > 0 else TURN_RIGHT
                kind = "far" if (turn == TURN_LEFT) != lh else "near"
            if kind == "far":
                needed.add((axis[i], "far"))
            pending.append((i, o, b_in, b_out, kind, turn))
    ordered = sorted(needed, key=lambda key: (key[0], key[1] == "far"))
    phase_of = {key: p for p, key in enumerate(ordered)}
    signal = _signal(rng, params, [kind for _, kind in ordered])
    for k, arm in enumerate(junction.arms):
        other = next((a for a in range(n_axes) if a != axis[k]), axis[k])
        c = crosswalks[arm_crosswalk[k]]
        crosswalks[arm_crosswalk[k]] = Crosswalk(c.fid, c.junction, phase_of[(other, "main")], c.polygon, c.ends,
                                                   c.chain, c.at_start, c.station)

    first_conn = len(connectors)
    for i, o, b_in, b_out, kind, turn in pending:
        bin_, bout = blocks[b_in], blocks[b_out]
        rbc_fid = fid()
        polys = []
        for li, lo_ in _lane_pairs(kind, len(bin_.lanes), len(bout.lanes), lh):
            lane_in, lane_out = bin_.lanes[li], bout.lanes[lo_]
            p0 = bin_.ref.offset(lane_in.offset, np.array(bin_.ref.length))
            p1 = bout.ref.offset(lane_out.offset, np.array(0.0))
            h0, h1 = bin_.ref.heading[-1], bout.ref.heading[0]
            chord = float(np.hypot(*(p1 - p0)))
            ref = resample(quintic(p0, chord * unit(h0), p1, chord * unit(h1), 200), 1.0)
            width = (lane_in.width + lane_out.width) / 2
            conn_fid, left_fid, right_fid = fid(), fid(), fid()
            boundaries.append(Boundary(left_fid, BOUNDARY_CONNECTOR, ref.offset(width / 2)))
            boundaries.append(Boundary(right_fid, BOUNDARY_CONNECTOR, ref.offset(-width / 2)))
            poly = shapely.Polygon(offset_polygon(ref, width / 2, -width / 2))
            polys.append(poly)
            limit = min(lane_in.speed_limit, lane_out.speed_limit)
            if turn != TURN_STRAIGHT:  # posted turn speed: its sharpest point at a design lateral acceleration
                limit = min(limit, float(np.sqrt(TURN_DESIGN_LAT_ACC / max(np.abs(ref.curvature).max(), 1e-6))))
            limit = np.nan if rng.random() < params.missing_speed_limit_p else limit
            connectors.append(Connector(
                fid=conn_fid, roadblock_connector=rbc_fid, junction=j, intersection=isect_fid,
                from_block=b_in, to_block=b_out, from_index=li, to_index=lo_, turn=turn, far_turn=kind == "far",
                phase=phase_of[(axis[i], "far" if kind == "far" else "main")], ref=ref, width=width,
                speed_limit=float(limit), stop_polygon=stop_fid[(b_in, li)], left_boundary=left_fid,
                right_boundary=right_fid, baseline_fid=fid(), polygon_fid=fid(), polygon=poly,
                crossings=_crossings(ref, width, crosswalks, arm_crosswalk),
            ))
        union = shapely.union_all(polys)
        if union.geom_type != "Polygon":
            union = union.convex_hull
        block_connectors.append(RoadblockConnector(rbc_fid, b_in, b_out, isect_fid, union))

    # intersection polygon: mouths plus every connector's swept area, cut at the mouths
    pts = []
    for arm in junction.arms:
        chain = net.chains[arm.chain]
        left, right = chain_extents(chain, lh)
        s = np.full(2, -0.3 if arm.at_start else chain.ref.length + 0.3)
        pts.append(chain.ref.offset(np.array([left, right]), s))
    swept = [shapely.get_coordinates(c.polygon.buffer(1.3, quad_segs=2)) for c in connectors[first_conn:]]
    hull = shapely.MultiPoint(np.concatenate(pts + swept)).convex_hull
    for arm in junction.arms:
        u = unit(arm.angle)
        far = junction.center + u * (junction.mouth + 0.3)
        side = np.array([-u[1], u[0]]) * 500.0
        keep = shapely.Polygon([far + side, far - side, far - side - u * 1000, far + side - u * 1000])
        hull = hull.intersection(keep)
    return Intersection(isect_fid, j, hull, signal)
