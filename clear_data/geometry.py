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


def polygon_centroid(quads: np.ndarray) -> np.ndarray:
    """Centroid of quadrilaterals as GEOS computes it (``Centroid::addShell``).  (K, 4, 2) → (K, 2)

    The ring is closed, every triangle is fanned from the first vertex (its corner sum and twice
    its signed area accumulated in ring order), then ``Σ a·c / 3 / Σ a``; bit for bit what
    shapely's ``centroid`` returns (checked on 2M boxes at UTM magnitudes), without building polygons.
    """
    ring = np.concatenate([quads, quads[:, :1]], axis=1)  # (K, 5, 2)
    base = ring[:, 0]
    cx = np.zeros(len(ring))
    cy = np.zeros(len(ring))
    area = np.zeros(len(ring))
    for i in range(4):
        p1, p2 = ring[:, i], ring[:, i + 1]
        a2 = (p1[:, 0] - base[:, 0]) * (p2[:, 1] - base[:, 1]) - (p2[:, 0] - base[:, 0]) * (p1[:, 1] - base[:, 1])
        cx = cx + a2 * (base[:, 0] + p1[:, 0] + p2[:, 0])
        cy = cy + a2 * (base[:, 1] + p1[:, 1] + p2[:, 1])
        area = area + a2
    return np.stack([cx / 3 / area, cy / 3 / area], axis=-1)


_SPLIT = 134217729.0  # 2**27 + 1: Dekker's split of a double into two 26-bit halves


def fma(a, b, c) -> np.ndarray:
    """``a·b + c`` rounded once, as a hardware fused multiply-add gives it, exactly, in plain numpy.

    Dekker's exact product, an exact sum, and one round-to-odd addition (Boldo & Melquiond,
    "Emulation of FMA and correctly rounded sums", 2008); exact barring overflow and underflow.
    Needed where the official code's BLAS ``ddot`` fuses its multiply-adds (see ``relative_angle``).
    """
    a, b, c = (np.asarray(v, dtype=np.float64) for v in (a, b, c))
    uh = a * b
    t = _SPLIT * a
    ah = t - (t - a)
    t = _SPLIT * b
    bh = t - (t - b)
    ul = ((ah * bh - uh) + ah * (b - bh) + (a - ah) * bh) + (a - ah) * (b - bh)  # uh + ul = a·b exactly
    th = c + uh
    z = th - c
    tl = (c - (th - z)) + (uh - z)  # th + tl = c + uh exactly
    s = tl + ul
    z = s - tl
    e = (tl - (s - z)) + (ul - z)  # s + e = tl + ul exactly
    odd = np.where((e != 0) & ((s.view(np.int64) & 1) == 0), np.nextafter(s, np.where(e > 0, np.inf, -np.inf)), s)
    return th + odd
