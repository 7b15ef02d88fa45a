"""Object boxes against the ego footprint: the overlap search NC and TTC share (spec §10.1, §11.2).

``object_boxes`` lays the observation out once per batch; ``near_pairs`` is the broad phase over
(proposal, step, object), ``boxes_overlap`` the exact narrow phase (shapely ``intersects``
semantics), ``relative_angle`` nuPlan's ahead / behind test with the official floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH, fma
from clear_data.pdm.records import Observation
from clear_data.pdm.scoring.footprint import EgoFootprint
from clear_data.pdm.scoring.overlap import rects_intersect

EGO_RADIUS = float(np.hypot(EGO_HALF_LENGTH, EGO_HALF_WIDTH))
STOPPED_SPEED_MPS = 5e-2  # nuPlan get_collision_type / is_track_stopped
AHEAD_RAD = np.deg2rad(30)
BEHIND_RAD = np.deg2rad(150)
RED_LIGHT = "red_light"


@dataclass(frozen=True)
class ObjectBoxes:
    """Observation boxes in the layouts the overlap tests need; build once per scene."""

    corners: np.ndarray  # (T_obs, A, 4, 2) FL, RL, RR, FR in nuPlan OrientedBox float order
    cos: np.ndarray  # (T_obs, A)
    sin: np.ndarray
    half_length: np.ndarray  # (A,)
    half_width: np.ndarray
    reach: np.ndarray  # (A,) centre distance beyond which the ego box cannot touch the object
    valid: np.ndarray  # (T_obs, A) present and scored (no red lights, not initially collided)


def object_boxes(obs: Observation, ignored_tokens=()) -> ObjectBoxes:
    """Corners and frames of every box; NC and TTC skip "red_light" tokens and ``ignored_tokens``."""
    hl, hw = obs.length / 2.0, obs.width / 2.0  # (A,)
    corners = obs.corners()  # (T, A, 4, 2)
    tokens = obs.tokens.astype(str)
    keep = np.char.find(tokens, RED_LIGHT) < 0
    if len(ignored_tokens):
        keep &= ~np.isin(tokens, np.asarray(list(ignored_tokens), dtype=str))
    return ObjectBoxes(corners, np.cos(obs.heading), np.sin(obs.heading), hl, hw,
                       EGO_RADIUS + np.hypot(hl, hw) + 1e-6, obs.present & keep[None])


def relative_angle(ego_pose: np.ndarray, track_xy: np.ndarray) -> np.ndarray:
    """nuPlan ``get_agent_relative_angle`` with the official floats.  (K, 3), (K, 2) → (K,)

    ``arccos(np.dot(e, d / np.linalg.norm(d)))`` with e = (cos h, sin h) and d from the rear axle to
    the track: both the norm (``d.dot(d)``) and the dot product of two 2-vectors go through BLAS
    ``ddot``, whose scalar tail fuses its multiply-adds, so each is ``fma(x₁, y₁, x₀·y₀)``. Nothing is
    clipped: a track dead ahead can give e·u = 1 + 2⁻⁵², whose arccos is NaN (neither ahead nor
    behind), and a track on the rear axle gives NaN too. ``track_xy`` must be the polygon centroid.
    """
    v = track_xy - ego_pose[:, :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(fma(v[:, 1], v[:, 1], v[:, 0] * v[:, 0]))
        u_x, u_y = v[:, 0] / norm, v[:, 1] / norm
        return np.arccos(fma(np.sin(ego_pose[:, 2]), u_y, np.cos(ego_pose[:, 2]) * u_x))


_GROUP_BITS = 6
_GROUP = 1 << _GROUP_BITS  # proposals per broad-phase box


def near_pairs(ego_x: np.ndarray, ego_y: np.ndarray, obj_x: np.ndarray, obj_y: np.ndarray, valid: np.ndarray,
               reach: np.ndarray):
    """Broad phase: (n, t, a) with ‖ego[n, t] − obj[t, a]‖ ≤ reach[a].  ego (N, T), obj / valid (T, A), reach (A,)

    Proposals are sorted by where they end and cut into groups of 64 whose per-step bounding
    boxes prune (group, t, object) blocks before the dense distance test.
    """
    N, T = ego_x.shape
    order = np.lexsort((ego_y[:, -1], ego_x[:, -1]))  # trajectories that end close are mostly close throughout
    G = -(-N // _GROUP)
    pad = G * _GROUP - N
    gx = np.pad(ego_x[order], ((0, pad), (0, 0)), constant_values=np.nan).reshape(G, _GROUP, T)
    gy = np.pad(ego_y[order], ((0, pad), (0, 0)), constant_values=np.nan).reshape(G, _GROUP, T)
    lo_x, hi_x = np.nanmin(gx, axis=1), np.nanmax(gx, axis=1)  # (G, T)
    lo_y, hi_y = np.nanmin(gy, axis=1), np.nanmax(gy, axis=1)
    with np.errstate(invalid="ignore"):
        dx = np.maximum(np.maximum(lo_x[..., None] - obj_x, obj_x - hi_x[..., None]), 0.0)  # (G, T, A)
        dy = np.maximum(np.maximum(lo_y[..., None] - obj_y, obj_y - hi_y[..., None]), 0.0)
        block = valid & (dx * dx + dy * dy <= reach * reach)
        g_k, t_k, a_k = np.unravel_index(np.flatnonzero(block), block.shape)  # (L,) blocks worth testing; 2x np.nonzero
        ddx = gx[g_k, :, t_k] - obj_x[t_k, a_k][:, None]  # (L, 64)
        ddy = gy[g_k, :, t_k] - obj_y[t_k, a_k][:, None]
        near = np.flatnonzero(ddx * ddx + ddy * ddy <= (reach * reach)[a_k][:, None])  # row-major, as np.nonzero
    k, i = near >> _GROUP_BITS, near & (_GROUP - 1)
    return order[g_k[k] * _GROUP + i], t_k[k], a_k[k]


def first_per_group(groups: tuple[np.ndarray, ...], order: tuple[np.ndarray, ...]) -> np.ndarray:
    """Index of the first row of each ``groups`` combination when rows are ordered by ``order``.

    Keys are non-negative integers; they are packed into one int64 so a single stable sort does.
    """
    keys = groups + order
    if not len(keys[0]):
        return np.zeros(0, dtype=np.int64)
    packed = np.zeros(len(keys[0]), dtype=np.int64)
    group_span = 1
    for i, k in enumerate(reversed(keys)):
        span = int(k.max()) + 1
        packed += k.astype(np.int64) * group_span
        group_span *= span
        if i == len(order) - 1:
            order_span = group_span
    idx = np.argsort(packed, kind="stable")
    group = packed[idx] // order_span
    new = np.r_[True, group[1:] != group[:-1]]
    return idx[new]


def boxes_overlap(ego: EgoFootprint, shift: tuple[np.ndarray, np.ndarray] | None, obs: Observation, boxes: ObjectBoxes,
                  n: np.ndarray, t: np.ndarray, j: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Does the ego box of (n, t), moved by shift = (dx, dy) (N, T) if given, meet object a at map j?  → (K,) bool"""
    T, A = ego.cx.shape[1], obs.x.shape[1]
    nt, ja = n * T + t, j * A + a  # flat indices: np.take is much faster than 2-D fancy indexing
    cx, cy = np.take(ego.cx, nt), np.take(ego.cy, nt)
    if shift is not None:
        sx, sy = np.take(shift[0], nt), np.take(shift[1], nt)
        cx, cy = cx + sx, cy + sy

    def quads(k):
        ego_quad = ego.coords[n[k], t[k], :4]
        if shift is not None:
            ego_quad = ego_quad + np.stack([sx[k], sy[k]], axis=-1)[:, None]
        return ego_quad, boxes.corners[j[k], a[k]]

    return rects_intersect(cx, cy, np.take(ego.cos, nt), np.take(ego.sin, nt), EGO_HALF_LENGTH, EGO_HALF_WIDTH,
                           np.take(obs.x, ja), np.take(obs.y, ja), np.take(boxes.cos, ja), np.take(boxes.sin, ja),
                           np.take(boxes.half_length, a), np.take(boxes.half_width, a), quads)


def overlapping_pairs(ego: EgoFootprint, obs: Observation, boxes: ObjectBoxes):
    """(n, t, a) where the ego box at t intersects object a at t."""
    T = ego.cx.shape[1]
    n, t, a = near_pairs(ego.cx, ego.cy, obs.x[:T], obs.y[:T], boxes.valid[:T], boxes.reach)
    hit = boxes_overlap(ego, None, obs, boxes, n, t, t, a)
    return n[hit], t[hit], a[hit]
