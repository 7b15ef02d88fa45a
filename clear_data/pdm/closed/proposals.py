"""PDM-Closed's proposals: 3 paths × 5 IDM policies unrolled along their paths (spec pdm-score-v1.md §4.2-§4.5, §4.9).

All 15 proposals advance together, one 0.1 s step at a time; the official generator unrolls
path by path, which is equivalent because paths never interact. Leader search is batched:
the corridors and the objects' progress along each path do not depend on the ego, so they are
computed for every even step up front; only the footprint-to-object distances follow the ego.

Quirk kept: the official code fills one leader buffer per step and path and reuses it for the
path's proposals in order, so a proposal inherits the previous proposal's leader velocity
(when its own leader is a red light or nothing is ahead) and rear length (when something is
ahead). That is a forward fill along the policies (``_forward_fill``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import CAP_STYLE

from clear_data.errors import ShapeError
from clear_data.geometry import EGO_HALF_WIDTH, EGO_LENGTH, ego_corners, wrap
from clear_data.pdm.closed.forecast import ClosedObservation
from clear_data.pdm.config import IdmConfig
from clear_data.pdm.spatial.path import PDMPath

LEADER_UPDATE_RATE = 2  # steps
STEP_S = 0.1


@dataclass(frozen=True)
class Rollout:
    """IDM unroll of P = paths × policies proposals (index = policies·path + policy) over S + 1 states."""

    poses: np.ndarray  # (P, S+1, 3) rear-axle x, y, heading on the path (zeros beyond the unrolled steps)
    progress: np.ndarray  # (P, S+1) IDM progress along the path
    velocity: np.ndarray  # (P, S+1) IDM velocity
    leader: np.ndarray  # (P, S+1, 3) leading agent: progress, velocity, rear length
    path_index: np.ndarray  # (P,) int
    policy_index: np.ndarray  # (P,) int


@dataclass(frozen=True)
class PathBatch:
    """The L proposal paths stacked; they share the centreline's vertex count K."""

    paths: tuple[PDMPath, ...]
    progress: np.ndarray  # (L, K)
    states: np.ndarray  # (L, K, 3) x, y, unwrapped heading
    length: np.ndarray  # (L,) progress[-1], the interpolation clip
    line_length: np.ndarray  # (L,) shapely length of the linestring (free-driving leader progress)

    @classmethod
    def of(cls, paths: list[PDMPath]) -> PathBatch:
        if len({len(p.progress) for p in paths}) != 1:
            raise ShapeError(f"proposal paths differ in vertex count: {[len(p.progress) for p in paths]}")
        progress = np.stack([p.progress for p in paths])
        return cls(tuple(paths), progress, np.stack([p.states for p in paths]), progress[:, -1].copy(),
                   shapely.length(np.array([p.linestring for p in paths], dtype=object)))

    def interpolate(self, path_index: np.ndarray, distances: np.ndarray, groups=None) -> np.ndarray:
        """``PDMPath.interpolate`` of each distance on its own path, batched.  (P,), (P,) → (P, 3)

        ``groups``: optional (path, slice) pairs covering the rows when they are sorted by path.
        """
        d = np.minimum(np.maximum(distances, 1e-5), self.length[path_index])  # np.clip(d, 1e-5, length)
        L, K = self.progress.shape
        hi = np.empty(len(d), dtype=np.int64)
        for p, sel in groups if groups is not None else ((p, path_index == p) for p in range(L)):
            hi[sel] = np.searchsorted(self.progress[p], d[sel])  # side="left", as interp1d
        hi = np.minimum(np.maximum(hi, 1), K - 1) + path_index * K  # rows of the flattened (L·K) arrays
        lo = hi - 1
        progress, states = self.progress.reshape(-1), self.states.reshape(-1, 3)
        x_lo, y_lo = progress[lo], states[lo]
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = (states[hi] - y_lo) / (progress[hi] - x_lo)[:, None]
        out = slope * (d - x_lo)[:, None] + y_lo
        out[:, 2] = wrap(out[:, 2])
        out[np.isnan(out)] = 0.0
        return out


@dataclass(frozen=True)
class LeaderSearch:
    """The non-collided objects in each path's corridor at every even step, padded to a common width W."""

    corridors: np.ndarray  # (L,) Polygon
    columns: np.ndarray  # (S, L, W) int observation columns in STRtree query order (padding 0)
    progress: np.ndarray  # (S, L, W) object centroid progress along the path (padding -inf: never ahead)

    @staticmethod
    def slot(time_idx: int) -> int:
        """Row of an even step in ``columns`` / ``progress`` (steps 2, 4, …)."""
        return time_idx // LEADER_UPDATE_RATE - 1

    def any_object(self, time_idx: int) -> bool:
        """Whether any corridor holds an object at this even step (else the leader is the path end)."""
        return bool(self.progress.shape[2]) and bool(np.isfinite(self.progress[self.slot(time_idx)]).any())


def project(path: PDMPath, xy: np.ndarray) -> np.ndarray:
    """Arc length of the closest path point (shapely ``line_locate_point``, the official call).  (..., 2) → (...)

    ``PDMPath.project`` gives the same floats with a KD-tree prefilter whose fixed cost only pays
    off for more than a few points, so single points go to shapely directly.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.size <= 2 * 8:
        return shapely.line_locate_point(path.linestring, shapely.points(xy.reshape(-1, 2))).reshape(xy.shape[:-1])
    return path.project(xy)


def target_velocities(speed_limit_mps: float | None, idm: IdmConfig) -> np.ndarray:
    """``BatchIDMPolicy.update``: fractions of the starting lane's limit, or of the fallback if it has none.  → (5,)"""
    fractions = np.asarray(idm.speed_limit_fractions, dtype=np.float64)
    if speed_limit_mps is None or np.isnan(speed_limit_mps):
        return fractions * np.full(len(fractions), idm.fallback_target_velocity_mps)
    return fractions * float(speed_limit_mps)


def leader_search(batch: PathBatch, initial_progress: np.ndarray, max_target_velocity: float,
                  observation: ClosedObservation, last_step: int, horizon_steps: int) -> LeaderSearch:
    """Corridors (``_get_driving_corridor``) and the objects in them at every even step 2 … ``last_step``."""
    reach = abs(max_target_velocity) * horizon_steps * STEP_S
    L = len(batch.paths)
    corridors = np.empty(L, dtype=object)
    corridors[:] = [
        path.substring(s0, s0 + reach).buffer(EGO_HALF_WIDTH, cap_style=CAP_STYLE.square)
        for path, s0 in zip(batch.paths, initial_progress)
    ]
    steps = range(LEADER_UPDATE_RATE, last_step + 1, LEADER_UPDATE_RATE)
    hit_slot, hit_path, hit_col = [], [], []  # one STRtree query per map keeps the official result order
    for slot, t in enumerate(steps):
        path_idx, cols = observation.trees[observation.map_index(t)].query(corridors, predicate="intersects")  # sorted by path
        hit_slot.append(np.full(len(cols), slot))
        hit_path.append(path_idx)
        hit_col.append(cols)
    hit_slot, hit_path, hit_col = (np.concatenate(h).astype(np.int64) for h in (hit_slot, hit_path, hit_col))
    keep = ~observation.collided[hit_col]
    hit_slot, hit_path, hit_col = hit_slot[keep], hit_path[keep], hit_col[keep]
    maps = np.array([observation.map_index(t) for t in steps], dtype=np.int64)
    centroids = observation.centroids[maps[hit_slot], hit_col]  # (n, 2)
    hit_progress = np.empty(len(hit_col))
    for p, path in enumerate(batch.paths):
        sel = hit_path == p
        if sel.any():
            hit_progress[sel] = project(path, centroids[sel])
    group = hit_slot * L + hit_path
    order = np.argsort(group, kind="stable")  # by (slot, path), query order kept within each
    group, hit_slot, hit_path, hit_col, hit_progress = group[order], hit_slot[order], hit_path[order], hit_col[order], hit_progress[order]
    first = np.searchsorted(group, group, side="left")
    rank = np.arange(len(group)) - first
    W = int(rank.max()) + 1 if len(rank) else 0
    columns = np.zeros((len(steps), L, W), dtype=np.int64)
    progress = np.full((len(steps), L, W), -np.inf)
    columns[hit_slot, hit_path, rank] = hit_col
    progress[hit_slot, hit_path, rank] = hit_progress
    return LeaderSearch(corridors, columns, progress)


def _leaders(t: int, poses: np.ndarray, progress: np.ndarray, path_index: np.ndarray, group_start: np.ndarray,
             batch: PathBatch, search: LeaderSearch, observation: ClosedObservation) -> np.ndarray:
    """``_update_leading_agents`` at an even step for proposals at their states t-1.  (P, 3), (P,) → (P, 3)"""
    P = len(progress)
    slot = search.slot(t)
    cols = search.columns[slot, path_index]  # (P, W)
    ahead = search.progress[slot, path_index] > progress[:, None]  # (P, W)
    has_ahead = ahead.any(axis=1)  # (P,)
    lead_velocity, sets_velocity = np.zeros(P), np.zeros(P, dtype=bool)
    lead_progress = batch.line_length[path_index]  # free driving: the path's end
    if has_ahead.any():
        dist = np.full(ahead.shape, np.inf)
        q, k = np.nonzero(ahead)
        footprints = shapely.polygons(ego_corners(poses))  # (P,)
        dist[q, k] = shapely.distance(footprints[q], observation.polygons[observation.map_index(t), cols[q, k]])
        nearest = cols[np.arange(P), np.argmin(dist, axis=1)]  # first minimum, in query order
        agent_velocity = observation.speed[nearest] * np.cos(wrap(observation.heading[nearest] - poses[:, 2]))
        lead_velocity = np.where(observation.is_agent[nearest], agent_velocity, 0.0)  # static objects: 0
        sets_velocity = has_ahead & ~observation.is_red_light[nearest]  # a red light leaves the buffer as it is
        lead_progress = np.where(has_ahead, progress + dist.min(axis=1), lead_progress)
    out = np.empty((P, 3))
    out[:, 0] = lead_progress
    out[:, 1] = _forward_fill(sets_velocity, lead_velocity, group_start)
    out[:, 2] = _forward_fill(~has_ahead, np.full(P, EGO_LENGTH / 2), group_start)
    return out


def _forward_fill(mask: np.ndarray, values: np.ndarray, group_start: np.ndarray) -> np.ndarray:
    """Value of the last masked entry at or before each position within its group, 0 if none.  (P,) → (P,)"""
    idx = np.where(mask, np.arange(len(mask)), -1)
    idx = np.maximum.accumulate(np.maximum(idx, group_start - 1))  # below the group start means "none yet"
    return np.where(idx >= group_start, values[np.maximum(idx, 0)], 0.0)


@dataclass(frozen=True)
class _Idm:
    """``BatchIDMPolicy`` parameters broadcast to the proposals being advanced."""

    target: np.ndarray  # (P,)
    g0: np.ndarray
    headway: np.ndarray
    a_max: np.ndarray
    b_max: np.ndarray
    comfort: np.ndarray  # 2·sqrt(a·b), the s* denominator
    exponent: int

    @classmethod
    def of(cls, targets: np.ndarray, idm: IdmConfig) -> _Idm:
        n = len(targets)
        a, b = np.full(n, idm.accel_max_mps2), np.full(n, idm.decel_max_mps2)
        return cls(targets, np.full(n, idm.min_gap_to_lead_agent_m), np.full(n, idm.headway_time_s), a, b,
                   2 * np.sqrt(a * b), int(idm.exponent))

    def step(self, x: np.ndarray, v: np.ndarray, leader: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``BatchIDMPolicy.propagate``: progress and velocity after one step.  (P,), (P,), (P, 3) → (P,), (P,)"""
        s_star = self.g0 + v * self.headway + (v * (v - leader[:, 1])) / self.comfort
        s_alpha = np.maximum(leader[:, 0] - x - leader[:, 2], self.g0)
        v_dot = self.a_max * (1 - (v / self.target) ** self.exponent - (s_star / s_alpha) ** 2)
        v_dot = np.minimum(np.maximum(v_dot, -self.b_max), self.a_max)  # np.clip(v_dot, -b, a)
        return x + dt * v, v + dt * v_dot


def initial_progress(batch: PathBatch, rear_axle: np.ndarray) -> np.ndarray:
    """Progress of the rear axle projected onto each path (``_initialize_states``).  → (L,)"""
    return np.array([float(project(path, np.asarray(rear_axle[:2], dtype=np.float64))) for path in batch.paths])


def unroll(batch: PathBatch, s0: np.ndarray, velocity_x: float, targets: np.ndarray, observation: ClosedObservation,
           search: LeaderSearch, idm: IdmConfig, num_steps: int, total_steps: int) -> Rollout:
    """``PDMGenerator.generate_proposals``: every path × policy from the ego's projection ``s0`` (L,) onto its path."""
    L, K = len(batch.paths), len(targets)
    path_index = np.repeat(np.arange(L), K)
    policy_index = np.tile(np.arange(K), L)
    poses = np.zeros((L * K, total_steps + 1, 3))
    progress = np.zeros((L * K, total_steps + 1))
    velocity = np.zeros((L * K, total_steps + 1))
    leader = np.zeros((L * K, total_steps + 1, 3))
    progress[:, 0] = s0[path_index]
    velocity[:, 0] = velocity_x
    poses[:, 0] = np.stack([path.interpolate(np.array([s]))[0] for path, s in zip(batch.paths, s0)])[path_index]
    rollout = Rollout(poses, progress, velocity, leader, path_index, policy_index)
    _advance(rollout, np.arange(L * K), range(1, num_steps + 1), batch, _Idm.of(targets[policy_index], idm), observation, search)
    return rollout


def extend(rollout: Rollout, proposal: int, batch: PathBatch, targets: np.ndarray, observation: ClosedObservation,
           search: LeaderSearch, idm: IdmConfig, from_step: int, to_step: int) -> Rollout:
    """``generate_trajectory``: a copy of the rollout with one proposal continued alone (own leader buffer)."""
    out = Rollout(rollout.poses.copy(), rollout.progress.copy(), rollout.velocity.copy(), rollout.leader.copy(),
                  rollout.path_index, rollout.policy_index)
    rows = np.array([proposal])
    _advance(out, rows, range(from_step + 1, to_step + 1), batch, _Idm.of(targets[out.policy_index[rows]], idm), observation, search)
    return out


def _advance(rollout: Rollout, rows: np.ndarray, steps: range, batch: PathBatch, idm: _Idm,
             observation: ClosedObservation, search: LeaderSearch) -> None:
    """Leader update, IDM step and pose per step for ``rows`` (sorted by path), written back into ``rollout``.

    Poses are only needed inside the loop where the next step searches leaders (footprint and
    heading at t−1); the others are interpolated in one batch afterwards, with the same floats.
    """
    path_index = rollout.path_index[rows]
    group_start = np.searchsorted(path_index, path_index, side="left")
    groups = [(int(p), slice(int(np.searchsorted(path_index, p)), int(np.searchsorted(path_index, p, side="right"))))
              for p in np.unique(path_index)]
    progress, velocity = rollout.progress[rows], rollout.velocity[rows]  # (P, S+1) working copies
    poses, leader = rollout.poses[rows], rollout.leader[rows]
    later = []
    for t in steps:
        if t % LEADER_UPDATE_RATE:
            leader[:, t] = leader[:, t - 1]
        else:
            leader[:, t] = _leaders(t, poses[:, t - 1], progress[:, t - 1], path_index, group_start, batch, search, observation)
        x, v = idm.step(progress[:, t - 1], velocity[:, t - 1], leader[:, t], STEP_S)
        progress[:, t], velocity[:, t] = x, v
        nxt = t + 1
        if nxt in steps and nxt % LEADER_UPDATE_RATE == 0 and search.any_object(nxt):
            poses[:, t] = batch.interpolate(path_index, x, groups)
        else:
            later.append(t)
    if later:
        P, n = len(rows), len(later)
        flat = batch.interpolate(np.repeat(path_index, n), progress[:, later].reshape(-1))  # (P·n, 3)
        poses[:, later] = flat.reshape(P, n, 3)
    rollout.progress[rows], rollout.velocity[rows], rollout.poses[rows], rollout.leader[rows] = progress, velocity, poses, leader
