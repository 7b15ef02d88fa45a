"""Off-road areas: a carpark with parking slots beside a straight stretch, a generic drivable
patch (not part of the PDM drivable area), and the walkways (sidewalk strips + junction corners).
"""

from __future__ import annotations

import numpy as np
import shapely

from clear_data.synth.network import Network
from clear_data.synth.records import Area, Carpark, FidCounter, Sidewalk
from clear_data.synth.roads import chain_extents, sidewalk_polygon

STRAIGHT_CURVATURE = 2e-4  # 1/m
SLOT_PITCH = 2.7  # m between parking slots


def _straight_window(ref, length: float, margin: float, rng) -> float | None:
    """A station s0 such that [s0, s0 + length] is straight and ≥ margin from both ends."""
    straight = np.abs(ref.curvature) < STRAIGHT_CURVATURE
    step = ref.step
    need = int(np.ceil(length / step)) + 1
    lo, hi = int(np.ceil(margin / step)), len(straight) - int(np.ceil(margin / step)) - need
    ok = [k for k in range(lo, max(lo, hi)) if straight[k:k + need].all()]
    if not ok:
        return None
    return float(ok[int(rng.integers(len(ok)))] * step)


def _rect(ref, s0: float, s1: float, q0: float, q1: float) -> shapely.Polygon:
    s = np.array([s0, s1, s1, s0])
    q = np.array([q0, q0, q1, q1])
    return shapely.Polygon(ref.offset(q, s))


def build_areas(net: Network, sidewalks: list[Sidewalk], rng,
                fid: FidCounter) -> tuple[list[Area], list[Sidewalk], list[Carpark]]:
    areas: list[Area] = []
    carparks: list[Carpark] = []
    used_chain = -1
    for c in rng.permutation(len(net.chains)):
        chain = net.chains[int(c)]
        length, depth = float(rng.uniform(40, 60)), float(rng.uniform(25, 32))
        s0 = _straight_window(chain.ref, length, 35.0, rng)
        if s0 is None:
            continue
        left_side = bool(rng.random() < 0.5)
        left, right = chain_extents(chain, net.left_hand)
        sign, edge = (1.0, left - 0.1) if left_side else (-1.0, right + 0.1)
        poly = _rect(chain.ref, s0, s0 + length, edge, edge + sign * depth)
        areas.append(Area(fid(), "carpark_areas", poly))
        slots = []
        for q in (depth - 2.8, 9.0):  # two rows of perpendicular bays, an aisle between them
            for s in np.arange(s0 + 3.0, s0 + length - 2.0, SLOT_PITCH):
                _, h = chain.ref.frame(np.array(s))
                xy = chain.ref.offset(edge + sign * q, np.array(s))
                slots.append([xy[0], xy[1], float(h) + sign * np.pi / 2])
        q_aisle = edge + sign * (12.0 + depth - 5.6) / 2
        aisle = chain.ref.offset(np.full(2, q_aisle), np.array([s0 + 3.0, s0 + length - 3.0]))
        frontage = chain.ref.offset(np.full(2, edge + sign * 1.0), np.array([s0 + 2.0, s0 + length - 2.0]))
        carparks.append(Carpark(len(areas) - 1, np.array(slots), aisle, frontage))
        out = []
        for walk in sidewalks:  # the carpark replaces the sidewalk along its frontage
            if walk.chain == chain.index and walk.left == left_side:
                out += [Sidewalk(walk.chain, walk.left, walk.offset, walk.s0, s0 - 1.0),
                        Sidewalk(walk.chain, walk.left, walk.offset, s0 + length + 1.0, walk.s1)]
            else:
                out.append(walk)
        sidewalks = out
        used_chain = chain.index
        break
    for c in rng.permutation(len(net.chains)):
        chain = net.chains[int(c)]
        if chain.index == used_chain:
            continue
        length = float(rng.uniform(12, 20))
        s0 = _straight_window(chain.ref, length, 35.0, rng)
        if s0 is None:
            continue
        left, right = chain_extents(chain, net.left_hand)
        q0 = left + chain.sidewalk if rng.random() < 0.5 else right - chain.sidewalk
        q1 = q0 + np.sign(q0 if q0 != 0 else 1) * float(rng.uniform(8, 12))
        areas.append(Area(fid(), "generic_drivable_areas", _rect(chain.ref, s0, s0 + length, q0, q1)))
        break

    for walk in sidewalks:
        areas.append(Area(fid(), "walkways", sidewalk_polygon(net.chains[walk.chain], walk)))
    for junction in net.junctions:  # corner pieces joining the sidewalks of neighbouring arms
        n = len(junction.arms)
        for k in range(n):
            a, b = junction.arms[k], junction.arms[(k + 1) % n]
            caps = []
            for arm, ccw in ((a, True), (b, False)):
                chain = net.chains[arm.chain]
                left = arm.at_start == ccw
                pieces = [w for w in sidewalks if w.chain == arm.chain and w.left == left]
                if not pieces:
                    continue
                walk = min(pieces, key=lambda w: w.s0) if arm.at_start else max(pieces, key=lambda w: w.s1)
                s = np.full(2, walk.s0 if arm.at_start else walk.s1)
                caps.append(chain.ref.offset(walk.offset + np.array([-0.5, 0.5]) * chain.sidewalk, s))
            if len(caps) == 2:
                corner = shapely.MultiPoint(np.concatenate(caps)).convex_hull
                if corner.geom_type == "Polygon":
                    areas.append(Area(fid(), "walkways", corner))
    return areas, sidewalks, carparks
