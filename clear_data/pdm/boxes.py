"""Box corners with nuPlan's operation order (``translate_longitudinally_and_laterally``), for PDM-Closed.

nuPlan adds one translation vector ``lat·(cos(h+π/2), sin(h+π/2)) + lon·(cos h, sin h)`` to the
centre; summing in another order moves corners by an ulp of the UTM coordinate (~1e-10 m),
enough to flip an exact touching test, so PDM-Closed's geometry uses this order.
"""

from __future__ import annotations

import numpy as np

from clear_data.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH, EGO_REAR_AXLE_TO_CENTER

_LON = np.array([1.0, -1.0, -1.0, 1.0])  # FL, RL, RR, FR
_LAT = np.array([1.0, 1.0, -1.0, -1.0])


def box_corners(center: np.ndarray, half_length, half_width) -> np.ndarray:
    """Corners FL, RL, RR, FR of boxes with centre poses (..., 3).  → (..., 4, 2)"""
    center = np.asarray(center, dtype=np.float64)
    h = center[..., 2:3]  # (..., 1)
    lon = _LON * np.asarray(half_length, dtype=np.float64)[..., None]  # (..., 4)
    lat = _LAT * np.asarray(half_width, dtype=np.float64)[..., None]
    half_pi = np.pi / 2.0
    tx = lat * np.cos(h + half_pi) + lon * np.cos(h)
    ty = lat * np.sin(h + half_pi) + lon * np.sin(h)
    return np.stack([center[..., 0:1] + tx, center[..., 1:2] + ty], axis=-1)


def ego_center_pose(rear_axle: np.ndarray) -> np.ndarray:
    """Footprint centre pose of rear-axle poses (..., 3) (``translate_longitudinally``).  → (..., 3)"""
    rear_axle = np.asarray(rear_axle, dtype=np.float64)
    h = rear_axle[..., 2]
    return np.stack(
        [rear_axle[..., 0] + EGO_REAR_AXLE_TO_CENTER * np.cos(h), rear_axle[..., 1] + EGO_REAR_AXLE_TO_CENTER * np.sin(h), h], axis=-1
    )


def ego_corners(rear_axle: np.ndarray) -> np.ndarray:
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
