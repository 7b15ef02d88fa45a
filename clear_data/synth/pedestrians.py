"""Pedestrians: walk polylines along sidewalks, wait at a crosswalk for the walk phase and for
committed vehicles to pass, cross, walk on; a few stand or stroll in the carpark.

The crowd reports which crosswalks are in use (someone crossing, or waiting while the walk
phase is on) so the vehicle simulator can yield before them.
"""

from __future__ import annotations

import numpy as np

from clear_data.synth.records import Sidewalk, SynthMap

WAIT_EPS = 1e-6


def _line(m: SynthMap, walk: Sidewalk, s0: float, s1: float) -> np.ndarray:
    chain = m.chains[walk.chain]
    n = max(2, int(np.ceil(abs(s1 - s0) / 2.0)) + 1)
    s = np.linspace(s0, s1, n)
    return chain.ref.offset(np.full(n, walk.offset), s)


def sidewalk_path(m: SynthMap, walk: Sidewalk, s_start: float, forward: bool, cross: bool, rng):
    """Points (K, 2) and per-segment crosswalk index (K-1,) for a walk along ``walk`` from s_start."""
    chain = m.chains[walk.chain]
    reaches_junction = (walk.s1 > chain.ref.length) if forward else (walk.s0 < 0)
    crosswalk = next((k for k, c in enumerate(m.crosswalks) if c.chain == walk.chain and c.at_start != forward), None)
    if not (cross and reaches_junction and crosswalk is not None):
        end = walk.s1 if forward else walk.s0
        pts = _line(m, walk, s_start, end)
        return pts, np.full(len(pts) - 1, -1)
    cw = m.crosswalks[crosswalk]
    s_mid = cw.station
    first = _line(m, walk, s_start, s_mid)
    near, far = (cw.ends[1], cw.ends[0]) if walk.left else (cw.ends[0], cw.ends[1])
    other = next((w for w in m.sidewalks if w.chain == walk.chain and w.left != walk.left
                  and w.s0 <= s_mid <= w.s1), None)
    pts = [first, near[None], far[None]]
    seg = [np.full(len(first) - 1, -1), [-1, crosswalk]]
    if other is not None:
        back = s_mid - rng.uniform(20, 60) if forward else s_mid + rng.uniform(20, 60)
        back = float(np.clip(back, other.s0, other.s1))
        after = _line(m, other, s_mid, back)
        pts.append(after)
        seg.append(np.full(len(after), -1))
    pts = np.concatenate(pts)
    return pts, np.concatenate([np.asarray(x) for x in seg])[: len(pts) - 1]


class Crowd:
    """M pedestrians on padded polylines; ``step`` advances them and returns the busy crosswalks."""

    def __init__(self, paths: list[tuple[np.ndarray, np.ndarray]], speed: np.ndarray, n_walks: int, steps: int):
        m = len(paths)
        k = max([len(p) for p, _ in paths] + [2])
        self.pts = np.zeros((m, k, 2))
        self.seg_cw = np.full((m, k - 1), -1, dtype=np.int64)
        for i, (p, cw) in enumerate(paths):
            p = p if len(p) >= 2 else np.repeat(p[:1], 2, axis=0)
            self.pts[i, :len(p)] = p
            self.pts[i, len(p):] = p[-1]
            self.seg_cw[i, :len(cw)] = cw
        seg = np.diff(self.pts, axis=1)  # (M, K-1, 2)
        self.seg_len = np.hypot(seg[..., 0], seg[..., 1])
        self.cum = np.concatenate([np.zeros((m, 1)), np.cumsum(self.seg_len, axis=1)], axis=1)  # (M, K)
        heading = np.arctan2(seg[..., 1], seg[..., 0])
        for i in range(m):  # zero-length segments keep the previous direction
            for j in range(1, k - 1):
                if self.seg_len[i, j] < 1e-9:
                    heading[i, j] = heading[i, j - 1]
        self.seg_heading = heading
        self.speed = np.asarray(speed, dtype=np.float64)
        self.u = np.zeros(m)
        self.waiting = np.full(m, -1, dtype=np.int64)
        self.n_walks = n_walks
        self.xy = np.zeros((steps, m, 2))
        self.heading = np.zeros((steps, m))
        self.velocity = np.zeros((steps, m))
        self._step = 0

    def _segment(self, u: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum((self.cum <= u[:, None]).sum(axis=1) - 1, 0), self.cum.shape[1] - 2)

    def _xy(self, u: np.ndarray, seg: np.ndarray) -> np.ndarray:
        rows = np.arange(len(u))
        w = np.minimum(np.maximum((u - self.cum[rows, seg]) / np.maximum(self.seg_len[rows, seg], 1e-9), 0.0), 1.0)
        return self.pts[rows, seg] * (1 - w)[:, None] + self.pts[rows, seg + 1] * w[:, None]

    def step(self, t: float, dt: float, walk_ok: np.ndarray, committed: np.ndarray) -> np.ndarray:
        """Record the current positions, then advance by dt; returns (W,) crosswalks in use."""
        busy = np.zeros(self.n_walks, dtype=bool)
        if len(self.u) == 0:
            self._step += 1
            return busy
        rows = np.arange(len(self.u))
        total = self.cum[:, -1]
        seg_now = self._segment(self.u)
        on_cw = self.seg_cw[rows, seg_now]
        crossing = (on_cw >= 0) & (self.u < total)
        busy[on_cw[crossing]] = True
        waiting = self.waiting >= 0
        busy[self.waiting[waiting]] |= walk_ok[self.waiting[waiting]]
        u_next = np.minimum(self.u + self.speed * dt, total)
        seg_next = self._segment(u_next)
        cw_next = self.seg_cw[rows, seg_next]
        entering = (seg_next != seg_now) & (cw_next >= 0)
        allowed = walk_ok[np.maximum(cw_next, 0)] & ~committed[np.maximum(cw_next, 0)]
        hold = entering & ~allowed
        u_next = np.where(hold, self.cum[rows, seg_next] - WAIT_EPS, u_next)
        seg_next = np.where(hold, np.maximum(seg_next - 1, 0), seg_next)
        self.waiting = np.where(hold, cw_next, -1)
        xy_now = self._xy(self.u, seg_now)
        if self._step < len(self.xy):
            self.xy[self._step] = xy_now
            self.heading[self._step] = self.seg_heading[rows, seg_now]
            self.velocity[self._step] = np.hypot(*(self._xy(u_next, seg_next) - xy_now).T) / dt
        self._step += 1
        self.u = u_next
        return busy
