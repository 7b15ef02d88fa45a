"""Routes: a movement at every junction (straight / near turn / far turn) and, for it, the connector
leaving the lane closest to the one the vehicle is in, so lane changes happen only where a turn
needs them; the ego's corridor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.synth.lanenet import LaneNet
from clear_data.synth.params import TURN_STRAIGHT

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
               allow_far: bool = True, avoid_revisit: bool = False, weights: dict[str, float] = MOVE_WEIGHTS,
               way: dict[int, tuple[frozenset[int], int]] | None = None, any_lane: bool = False,
               first: int = -1) -> Route:
    """``weights``: of the movement kinds at a junction. ``way``: the ego's lanes per roadblock and the roadblock
    it takes next (:func:`ego_way`); on those roadblocks the route leaves the ego's lanes only the ego's way.
    ``any_lane``: the first movement may need more lane changes than the first road has room for (the caller
    then starts the vehicle in another lane). ``first``: the connector to take at the first junction."""
    pieces, exits, entry = [block], [], [float(net.lane_offsets[block, lane])]
    total, cur, cur_lane = net.length[block] - s0, block, lane
    visited = {int(net.block_end[block])}
    way = way or {}
    while total < min_length:
        options = net.block_out[cur]
        moves = sorted({int(net.to_block[o]) for o in options})
        kinds = {}
        for o in options:
            kinds[int(net.to_block[o])] = ("straight" if net.turn[o] == TURN_STRAIGHT else "far" if net.far_turn[o] else "near")
        moves = [b for b in moves if allow_far or kinds[b] != "far"] or moves
        room = net.length[cur] - (s0 if len(pieces) == 1 else 0.0) - 20.0

        def lane_to(b: int) -> int:  # the connector to b leaving the lane closest to the current one
            return min((int(o) for o in options if net.to_block[o] == b), key=lambda o: abs(int(net.from_index[o]) - cur_lane))

        reach = [b for b in moves if abs(int(net.from_index[lane_to(b)]) - cur_lane) * 60.0 <= max(room, 0.0)]
        if not (any_lane and len(pieces) == 1):
            moves = reach or moves  # turns that need more lane changes than the road has room for are skipped
        if avoid_revisit:
            moves = [b for b in moves if int(net.block_end[b]) not in visited] or moves
        if cur in way:  # a vehicle waiting in the ego's lane for another phase would hold the ego at its green
            lanes, ego_next = way[cur]
            if cur_lane in lanes and ego_next in reach:
                moves = [ego_next]
            else:
                moves = [b for b in moves if b == ego_next or int(net.from_index[lane_to(b)]) not in lanes] or moves
        w = np.array([weights[kinds[b]] for b in moves])
        nxt = moves[int(rng.choice(len(moves), p=w / w.sum()))]
        conn = lane_to(nxt)
        if len(pieces) == 1 and first >= 0:
            nxt, conn = int(net.to_block[first]), first
        exits += [int(net.from_index[conn]), -1]
        pieces += [conn, nxt]
        entry += [0.0, float(net.lane_offsets[nxt, net.to_index[conn]])]
        total += net.length[conn] + net.length[nxt]
        cur, cur_lane = nxt, int(net.to_index[conn])
        visited.add(int(net.block_end[nxt]))
    exits.append(-1)
    return Route(pieces, exits, entry)


def ego_way(net: LaneNet, route: Route) -> dict[int, tuple[frozenset[int], int]]:
    """Roadblock of the ego's route → (the lane the ego leaves it from, the roadblock it takes next)."""
    way = {}
    for r in range(0, len(route.pieces) - 2, 2):
        b, conn = route.pieces[r], route.pieces[r + 1]
        way.setdefault(b, (frozenset({int(net.from_index[conn])}), route.pieces[r + 2]))
    return way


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
