"""The map as the traffic simulator sees it: *pieces* (roadblocks, then connectors) with a station
frame, speed limits, signal timing, connector conflicts and crosswalk crossings, as flat arrays.

Built once per map and shared by every log of that location. Piece p < n_blocks is roadblock p
of the SynthMap; piece n_blocks + c is connector c.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from clear_data.synth.records import SynthMap

WALK_CLEARANCE = 3.0  # s before the end of green after which no pedestrian starts to cross
WALK_MAX = 8.0  # s of WALK at the start of the phase; then flashing DON'T WALK (no one starts to cross)
SWEPT_HALF_WIDTH = 1.5  # m either side of a connector's reference line that its vehicles cover (widest 2.6 m + margin)


@dataclass(frozen=True)
class LaneNet:
    n_blocks: int
    length: np.ndarray  # (P,) m
    is_conn: np.ndarray  # (P,) bool
    limit: np.ndarray  # (P,) m/s
    kappa_max: np.ndarray  # (P,) 1/m, sharpest curvature of the piece
    ref_start: np.ndarray  # (P,) first sample of the piece in xy/heading/curvature
    ref_step: np.ndarray  # (P,) m between samples
    ref_count: np.ndarray  # (P,)
    xy: np.ndarray  # (S, 2) all reference samples
    heading: np.ndarray  # (S,)
    curvature: np.ndarray  # (S,)
    lane_offsets: np.ndarray  # (B, 3) lane-centre offsets, NaN-padded
    lane_count: np.ndarray  # (B,)
    lane_offsets_padded: np.ndarray  # (B, 3) as lane_offsets, padded with a far-away offset
    from_block: np.ndarray  # (P,) connectors: roadblock piece they leave (-1 for roads)
    from_index: np.ndarray  # (P,) lane index they leave
    to_block: np.ndarray  # (P,)
    to_index: np.ndarray  # (P,)
    start_group: np.ndarray  # (P,) connectors leaving the same lane share it (-1 for roads)
    end_group: np.ndarray  # (P,) connectors entering the same lane share it
    turn: np.ndarray  # (P,) turn_type_fid (connectors)
    far_turn: np.ndarray  # (P,) bool
    sig_cycle: np.ndarray  # (P,) signal timing of the connector's phase (roads: cycle 0)
    sig_offset: np.ndarray
    sig_start: np.ndarray
    sig_green_end: np.ndarray
    sig_amber_end: np.ndarray
    conflict: np.ndarray  # (P, P) bool, connectors whose swept areas cross
    cross_piece: np.ndarray  # (X,) connector piece of each crosswalk crossing
    cross_walk: np.ndarray  # (X,) crosswalk index
    cross_s_in: np.ndarray  # (X,)
    cross_s_out: np.ndarray  # (X,)
    walk_cycle: np.ndarray  # (W,) per crosswalk: timing of its walk phase
    walk_offset: np.ndarray
    walk_start: np.ndarray
    walk_end: np.ndarray
    walk_junction: np.ndarray  # (W,) junction whose signal times the crosswalk
    block_out: tuple[np.ndarray, ...]  # per roadblock, connector pieces leaving it
    block_end: np.ndarray  # (B,) junction a roadblock leads into
    block_id: np.ndarray  # (P,) nuPlan id for the route: lane-group fid or lane-group-connector fid
    piece_fid: np.ndarray  # (P,) roadblock / lane connector fid
    intersection: np.ndarray  # (P,) junction of a connector (-1 for roads)

    @property
    def n_pieces(self) -> int:
        return len(self.length)

    def sample(self, piece: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference point (..., 2), heading (...) and curvature (...) at station s of each piece."""
        piece = np.asarray(piece)
        f = np.minimum(np.maximum(np.asarray(s, dtype=np.float64), 0.0), self.length[piece]) / self.ref_step[piece]
        i = np.minimum(f.astype(np.int64), self.ref_count[piece] - 2)
        w = f - i
        g = self.ref_start[piece] + i
        xy = self.xy[g] * (1 - w)[..., None] + self.xy[g + 1] * w[..., None]
        heading = self.heading[g] * (1 - w) + self.heading[g + 1] * w
        return xy, heading, self.curvature[g] * (1 - w) + self.curvature[g + 1] * w

    def lights(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per piece at time t: may enter (green or amber), amber, seconds of amber left."""
        cycle = np.where(self.sig_cycle > 0, self.sig_cycle, 1.0)
        tau = np.mod(t + self.sig_offset, cycle)
        active = (tau >= self.sig_start) & (tau < self.sig_amber_end)
        amber = active & (tau >= self.sig_green_end)
        active = active | ~self.is_conn
        return active, amber & self.is_conn, np.where(amber, self.sig_amber_end - tau, 0.0)

    def walk(self, t: float) -> np.ndarray:
        """(W,) crosswalks pedestrians may start to cross at time t."""
        tau = np.mod(t + self.walk_offset, self.walk_cycle)
        return (tau >= self.walk_start) & (tau < self.walk_end)


def build_lanenet(m: SynthMap) -> LaneNet:
    blocks, conns = m.roadblocks, m.connectors
    nb, nc = len(blocks), len(conns)
    refs = [b.ref for b in blocks] + [c.ref for c in conns]
    counts = np.array([len(r.xy) for r in refs])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    lane_offsets = np.full((nb, 3), np.nan)
    for k, b in enumerate(blocks):
        lane_offsets[k, :len(b.lanes)] = b.offsets

    def conn_col(get, road_value=-1, dtype=np.int64):
        return np.array([road_value] * nb + [get(c) for c in conns], dtype=dtype)

    groups: dict[tuple[int, int], int] = {}
    start_group = conn_col(lambda c: groups.setdefault(("s", c.from_block, c.from_index), len(groups)))
    end_group = conn_col(lambda c: groups.setdefault(("e", c.to_block, c.to_index), len(groups)))
    signals = [m.intersections[c.junction].signal for c in conns]
    limit = np.array([b.speed_limit for b in blocks] + [
        c.speed_limit if np.isfinite(c.speed_limit) else min(blocks[c.from_block].speed_limit, blocks[c.to_block].speed_limit)
        for c in conns])

    conflict = np.zeros((nb + nc, nb + nc), dtype=bool)
    # what vehicles sweep (not the lane polygons: neighbouring lanes' polygons touch, their traffic does not)
    lines = np.array([shapely.LineString(c.ref.xy) for c in conns], dtype=object)
    polys = shapely.buffer(lines, SWEPT_HALF_WIDTH, cap_style="flat")
    tree = shapely.STRtree(polys)
    a, b = tree.query(polys, predicate="intersects")
    for i, j in zip(a.tolist(), b.tolist()):
        if i >= j or conns[i].junction != conns[j].junction:
            continue
        same = start_group[nb + i] == start_group[nb + j] or end_group[nb + i] == end_group[nb + j]
        if not same and polys[i].intersection(polys[j]).area > 0.5:
            conflict[nb + i, nb + j] = conflict[nb + j, nb + i] = True

    crossings = [(nb + k, x.crosswalk, x.s_in, x.s_out) for k, c in enumerate(conns) for x in c.crossings]
    cross = np.array(crossings, dtype=np.float64).reshape(-1, 4)
    walk_sig = [(m.intersections[w.junction].signal, w.walk_phase) for w in m.crosswalks]
    block_out = [[] for _ in range(nb)]
    for k, c in enumerate(conns):
        block_out[c.from_block].append(nb + k)
    return LaneNet(
        n_blocks=nb,
        length=np.array([r.length for r in refs]),
        is_conn=np.arange(nb + nc) >= nb,
        limit=limit,
        kappa_max=np.array([np.abs(r.curvature).max() for r in refs]),
        ref_start=starts,
        ref_step=np.array([r.step for r in refs]),
        ref_count=counts,
        xy=np.concatenate([r.xy for r in refs]),
        heading=np.concatenate([r.heading for r in refs]),
        curvature=np.concatenate([r.curvature for r in refs]),
        lane_offsets=lane_offsets,
        lane_count=np.array([len(b.lanes) for b in blocks]),
        lane_offsets_padded=np.nan_to_num(lane_offsets, nan=1e6),
        from_block=conn_col(lambda c: c.from_block),
        from_index=conn_col(lambda c: c.from_index),
        to_block=conn_col(lambda c: c.to_block),
        to_index=conn_col(lambda c: c.to_index),
        start_group=start_group,
        end_group=end_group,
        turn=conn_col(lambda c: c.turn, 0),
        far_turn=conn_col(lambda c: c.far_turn, False, bool),
        sig_cycle=np.concatenate([np.zeros(nb), [s.cycle for s in signals]]),
        sig_offset=np.concatenate([np.zeros(nb), [s.offset for s in signals]]),
        sig_start=np.concatenate([np.zeros(nb), [s.start[c.phase] for s, c in zip(signals, conns)]]),
        sig_green_end=np.concatenate([np.full(nb, np.inf), [s.green_end[c.phase] for s, c in zip(signals, conns)]]),
        sig_amber_end=np.concatenate([np.full(nb, np.inf), [s.amber_end[c.phase] for s, c in zip(signals, conns)]]),
        conflict=conflict,
        cross_piece=cross[:, 0].astype(np.int64),
        cross_walk=cross[:, 1].astype(np.int64),
        cross_s_in=cross[:, 2],
        cross_s_out=cross[:, 3],
        walk_cycle=np.array([s.cycle for s, _ in walk_sig]),
        walk_offset=np.array([s.offset for s, _ in walk_sig]),
        walk_start=np.array([s.start[p] for s, p in walk_sig]),
        walk_end=np.array([min(s.green_end[p] - WALK_CLEARANCE, s.start[p] + WALK_MAX) for s, p in walk_sig]),
        walk_junction=np.array([w.junction for w in m.crosswalks], dtype=np.int64),
        block_out=tuple(np.array(v, dtype=np.int64) for v in block_out),
        block_end=np.array([b.end_junction for b in blocks], dtype=np.int64),
        block_id=np.array([b.fid for b in blocks] + [c.roadblock_connector for c in conns], dtype=np.int64),
        piece_fid=np.array([b.fid for b in blocks] + [c.fid for c in conns], dtype=np.int64),
        intersection=conn_col(lambda c: c.junction),
    )
