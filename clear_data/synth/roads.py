"""Roads: each chain becomes two lane groups (roadblocks) of parallel lanes, their boundaries,
a road segment and a sidewalk on each side.

Lanes are lateral offsets of the chain centreline, so every lane of a road shares one station
frame (the simulator moves vehicles in (station, offset) and changes lanes by moving the offset).
Right-hand traffic puts the a→b lanes right of the centreline; left-hand traffic mirrors it.
Lane index 0 is the leftmost lane in driving direction, as in nuPlan.
"""

from __future__ import annotations

import numpy as np
import shapely

from clear_data.errors import MapError
from clear_data.synth.curves import offset_polygon
from clear_data.synth.network import Chain, Network
from clear_data.synth.params import BOUNDARY_DIVIDER, BOUNDARY_EDGE
from clear_data.synth.records import Area, Boundary, FidCounter, Lane, Roadblock, Sidewalk

SIDEWALK_OVERRUN = 5.0  # m a sidewalk reaches past the mouth, to meet the crosswalk


def chain_extents(chain: Chain, left_hand: bool) -> tuple[float, float]:
    """(left, right) lateral extent of the carriageway on the chain centreline (right is negative)."""
    w, sh = chain.lane_width, chain.shoulder
    if left_hand:
        return chain.lanes_ab * w + sh, -(chain.lanes_ba * w + sh)
    return chain.lanes_ba * w + sh, -(chain.lanes_ab * w + sh)


def _polygon(ring: np.ndarray, what: str) -> shapely.Polygon:
    poly = shapely.Polygon(ring)
    if not poly.is_valid:
        raise MapError(f"synthetic {what} polygon is invalid (offset larger than the curve radius?)")
    return poly


def _roadblock(chain: Chain, forward: bool, left_hand: bool, fid: FidCounter,
               boundaries: list[Boundary], start: int, end: int) -> Roadblock:
    ref = chain.ref if forward else chain.ref.reversed()
    n = chain.lanes_ab if forward else chain.lanes_ba
    w = chain.lane_width
    widths = np.full(n, w)
    widths[0 if left_hand else -1] += chain.shoulder  # the kerb lane is wider
    left_edge = float(widths.sum()) if left_hand else 0.0
    block_fid = fid()
    edges = left_edge - np.concatenate([[0.0], np.cumsum(widths)])  # (n+1,) boundary offsets, left to right
    bfids = []
    for k, e in enumerate(edges):
        bfids.append(fid())
        kind = BOUNDARY_EDGE if k in (0, n) else BOUNDARY_DIVIDER
        boundaries.append(Boundary(bfids[-1], kind, ref.offset(float(e))))
    # driving line: the middle of a lane, but a lane-width from the inner boundary in the kerb lane: its shoulder
    # stays as margin to the kerb (a tracker replaying a logged path through a bend swings out by up to ~1 m)
    centre = (edges[:-1] + edges[1:]) / 2
    kerb = 0 if left_hand else n - 1
    centre[kerb] = edges[1] + w / 2 if left_hand else edges[n - 1] - w / 2
    lanes = []
    for k in range(n):
        lane_fid = fid()
        lanes.append(Lane(
            fid=lane_fid, roadblock=block_fid, index=k, offset=float(centre[k]), width=float(widths[k]),
            edges=(float(edges[k]), float(edges[k + 1])),
            speed_limit=chain.speed_limit, left_boundary=bfids[k], right_boundary=bfids[k + 1],
            baseline_fid=fid(), polygon=_polygon(offset_polygon(ref, edges[k], edges[k + 1]), "lane"),
        ))
    return Roadblock(
        fid=block_fid, chain=chain.index, forward=forward, ref=ref, lanes=tuple(lanes),
        left_edge=float(edges[0]), right_edge=float(edges[-1]), start_junction=start, end_junction=end,
        speed_limit=chain.speed_limit, polygon=_polygon(offset_polygon(ref, edges[0], edges[-1]), "roadblock"),
    )


def build_roads(network: Network, fid: FidCounter) -> tuple[list[Roadblock], list[Boundary], list[Area], list[Sidewalk]]:
    """Roadblocks (a→b then b→a per chain), boundaries, road segments and sidewalks."""
    roadblocks, boundaries, areas, sidewalks = [], [], [], []
    for chain in network.chains:
        roadblocks.append(_roadblock(chain, True, network.left_hand, fid, boundaries, chain.junction_a, chain.junction_b))
        roadblocks.append(_roadblock(chain, False, network.left_hand, fid, boundaries, chain.junction_b, chain.junction_a))
        left, right = chain_extents(chain, network.left_hand)
        areas.append(Area(fid(), "road_segments", _polygon(offset_polygon(chain.ref, left, right), "road segment")))
        sw = chain.sidewalk
        s0, s1 = -SIDEWALK_OVERRUN, chain.ref.length + SIDEWALK_OVERRUN
        sidewalks.append(Sidewalk(chain.index, True, left + sw / 2, s0, s1))
        sidewalks.append(Sidewalk(chain.index, False, right - sw / 2, s0, s1))
    return roadblocks, boundaries, areas, sidewalks


def sidewalk_polygon(chain: Chain, walk: Sidewalk) -> shapely.Polygon:
    """Strip of the chain's sidewalk width around the walking line, over [s0, s1]."""
    s = np.linspace(walk.s0, walk.s1, max(3, int(np.ceil(walk.s1 - walk.s0)) + 1))
    half = chain.sidewalk / 2
    outer = chain.ref.offset(np.full_like(s, walk.offset + half), s)
    inner = chain.ref.offset(np.full_like(s, walk.offset - half), s)
    return _polygon(np.concatenate([outer, inner[::-1], outer[:1]]), "walkway")
