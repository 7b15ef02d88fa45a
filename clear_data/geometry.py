"""SE(2) and box geometry shared by every stage. Pure numpy, float64, batched over leading axes.

Conventions follow NAVSIM/nuPlan exactly (see ../shared/spec): headings wrap with ``atan2`` in
NAVSIM code and with ``principal_value`` in nuPlan code; the two differ only at ±π.
"""

from __future__ import annotations

import numpy as np

# nuPlan Chrysler Pacifica (vehicle_parameters.py). Metres.
EGO_WIDTH = 2.297
EGO_LENGTH = 5.176
EGO_FRONT_LENGTH = 4.049
EGO_REAR_LENGTH = 1.127
EGO_WHEEL_BASE = 3.089
EGO_HALF_LENGTH = EGO_LENGTH / 2.0
EGO_HALF_WIDTH = EGO_WIDTH / 2.0
EGO_REAR_AXLE_TO_CENTER = EGO_HALF_LENGTH - EGO_REAR_LENGTH  # 1.461


def wrap(angle):
    """NAVSIM's heading wrap, ``atan2(sin, cos)`` in [-π, π]."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def principal_value(angle):
    """nuPlan's heading wrap, ``((a + π) mod 2π) − π`` in [-π, π).

    ``x mod 2π`` is exactly x for 0 ≤ x < 2π, so only the rare out-of-range entries pay for the
    (slow) floating-point remainder; the bits are those of the plain formula.
    """
    shifted = np.asarray(angle, dtype=np.float64) + np.pi
    outside = ~((shifted >= 0.0) & (shifted < 2.0 * np.pi))
    if outside.any():
        shifted = np.where(outside, shifted % (2.0 * np.pi), shifted)
    return shifted - np.pi


def yaw_from_quaternion(q) -> np.ndarray:
    """pyquaternion ``yaw_pitch_roll[0]`` of (w, x, y, z) quaternions.  (..., 4) → (...)

    Like pyquaternion, a quaternion is normalised only when its squared norm is off 1 by ≥ 1e-14.
    """
    q = np.asarray(q, dtype=np.float64)
    sum_sq = np.sum(q * q, axis=-1, keepdims=True)
    unit = np.abs(1.0 - sum_sq) < 1e-14
    q = np.where(unit | (sum_sq <= 0), q, q / np.sqrt(np.where(sum_sq > 0, sum_sq, 1.0)))
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z))


def absolute_to_relative(poses, origin) -> np.ndarray:
    """Global poses (..., 3) in the frame of ``origin`` (..., 3) (pdm_geometry_utils)."""
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    dx = poses[..., 0] - origin[..., 0]
    dy = poses[..., 1] - origin[..., 1]
    c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    dh = poses[..., 2] - origin[..., 2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(dh), np.cos(dh))], axis=-1)


def relative_to_absolute(poses, origin) -> np.ndarray:
    """Ego-frame poses (..., 3) → global with homogeneous matrices, as nuPlan's ``relative_to_absolute_poses``.

    ``T_abs = T(origin) @ T(rel)``; heading = ``atan2(T[1,0], T[0,0])``.  origin: (3,) or broadcastable.
    """
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    co, so = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    cr, sr = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    # entries of T(o) @ T(r); the matrix product order matters for the last bits
    r00 = co * cr + (-so) * sr
    r10 = so * cr + co * sr
    x = co * poses[..., 0] + (-so) * poses[..., 1] + origin[..., 0]
    y = so * poses[..., 0] + co * poses[..., 1] + origin[..., 1]
    return np.stack([x, y, np.arctan2(r10, r00)], axis=-1)


def rotate(xy, heading) -> np.ndarray:
    """Rotate (..., 2) vectors counter-clockwise by ``heading`` (...)."""
    xy = np.asarray(xy, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([xy[..., 0] * c - xy[..., 1] * s, xy[..., 0] * s + xy[..., 1] * c], axis=-1)


_LON = np.array([1.0, -1.0, -1.0, 1.0])  # corner order FL, RL, RR, FR (nuPlan ``OrientedBox.all_corners``)
_LAT = np.array([1.0, 1.0, -1.0, -1.0])


def box_corners(center, half_length, half_width) -> np.ndarray:
    """Corners FL, RL, RR, FR of boxes with centre poses (..., 3).  → (..., 4, 2)

    nuPlan's operation order (``translate_longitudinally_and_laterally``): one translation
    ``lat·(cos(h+π/2), sin(h+π/2)) + lon·(cos h, sin h)`` added to the centre. Another order moves
    corners by an ulp of the UTM coordinate (~1e-10 m), enough to flip an exact touching test.
    """
    center = np.asarray(center, dtype=np.float64)
    h = center[..., 2:3]  # (..., 1)
    lon = _LON * np.asarray(half_length, dtype=np.float64)[..., None]  # (..., 4)
    lat = _LAT * np.asarray(half_width, dtype=np.float64)[..., None]
    half_pi = np.pi / 2.0
    tx = lat * np.cos(h + half_pi) + lon * np.cos(h)
    ty = lat * np.sin(h + half_pi) + lon * np.sin(h)
    return np.stack([center[..., 0:1] + tx, center[..., 1:2] + ty], axis=-1)


def ego_center_pose(rear_axle) -> np.ndarray:
    """Footprint centre pose of rear-axle poses (..., 3) (nuPlan ``translate_longitudinally``).  → (..., 3)"""
    rear_axle = np.asarray(rear_axle, dtype=np.float64)
    h = rear_axle[..., 2]
    return np.stack(
        [rear_axle[..., 0] + EGO_REAR_AXLE_TO_CENTER * np.cos(h), rear_axle[..., 1] + EGO_REAR_AXLE_TO_CENTER * np.sin(h), h], axis=-1
    )


def ego_corners(rear_axle) -> np.ndarray:
    """Ego footprint corners FL, RL, RR, FR for rear-axle poses (..., 3).  → (..., 4, 2)

    Same floats as ``box_corners(ego_center_pose(rear_axle), …)``, with the trigonometry shared.
    """
    rear_axle = np.asarray(rear_axle, dtype=np.float64)
    h = rear_axle[..., 2:3]  # (..., 1)
    c, s = np.cos(h), np.sin(h)
    cl, sl = np.cos(h + np.pi / 2.0), np.sin(h + np.pi / 2.0)
    cx = rear_axle[..., 0:1] + EGO_REAR_AXLE_TO_CENTER * c
    cy = rear_axle[..., 1:2] + EGO_REAR_AXLE_TO_CENTER * s
    lon, lat = _LON * EGO_HALF_LENGTH, _LAT * EGO_HALF_WIDTH  # (4,)
    out = np.empty(rear_axle.shape[:-1] + (4, 2))
    out[..., 0] = cx + (lat * cl + lon * c)
    out[..., 1] = cy + (lat * sl + lon * s)
    return out
