"""Ego footprint corners and centre from simulated states (spec §6, ``state_array_to_coords_array``).

The float order is NAVSIM's: centre = rear axle + r·(cos, sin); corner = centre + (lat·cos(h+π/2) + lon·cos h).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.geometry import EGO_HALF_LENGTH, EGO_HALF_WIDTH, EGO_REAR_AXLE_TO_CENTER
from clear_data.pdm.config import HEADING, X, Y

# BBCoordsIndex
FRONT_LEFT, REAR_LEFT, REAR_RIGHT, FRONT_RIGHT, CENTER = range(5)
_LON = (EGO_HALF_LENGTH, -EGO_HALF_LENGTH, -EGO_HALF_LENGTH, EGO_HALF_LENGTH)
_LAT = (EGO_HALF_WIDTH, EGO_HALF_WIDTH, -EGO_HALF_WIDTH, -EGO_HALF_WIDTH)


@dataclass(frozen=True)
class EgoFootprint:
    """The ego box of every proposal and step, in the layouts the metrics need."""

    coords: np.ndarray  # (N, T, 5, 2) FL, RL, RR, FR, centre (official floats)
    cx: np.ndarray  # (N, T) centre, contiguous
    cy: np.ndarray
    cos: np.ndarray  # (N, T) cos / sin of the heading
    sin: np.ndarray


_POSES = 1 << 13  # poses per pass: the per-corner temporaries stay in cache


def ego_footprint(states: np.ndarray) -> EgoFootprint:
    """Corners and centre with NAVSIM's float order: centre + (lat·cos(h+π/2) + lon·cos h)."""
    if states.ndim < 2:  # a single state
        one = ego_footprint(states[None])
        return EgoFootprint(one.coords[0], one.cx[0], one.cy[0], one.cos[0], one.sin[0])
    shape = states.shape[:-1]  # (N, T)
    coords = np.empty(shape + (5, 2))  # (N, T, 5, 2)
    cx, cy, cos, sin = (np.empty(shape) for _ in range(4))
    half_pi = np.pi / 2.0
    per = max(1, _POSES // max(1, int(np.prod(shape[1:]))))  # leading rows per pass (states may be N-fastest)
    for r in range(0, shape[0], per):
        rows = slice(r, r + per)
        h = states[rows, ..., HEADING]
        c, s = np.cos(h), np.sin(h)
        cos_lat, sin_lat = np.cos(h + half_pi), np.sin(h + half_pi)  # not ∓sin/cos: the official floats
        x = np.add(states[rows, ..., X], EGO_REAR_AXLE_TO_CENTER * c, out=cx[rows])
        y = np.add(states[rows, ..., Y], EGO_REAR_AXLE_TO_CENTER * s, out=cy[rows])
        out = coords[rows]
        for i, (lon, lat) in enumerate(zip(_LON, _LAT)):  # translate_lon_lat
            np.add(x, (lat * cos_lat) + (lon * c), out=out[..., i, 0])
            np.add(y, (lat * sin_lat) + (lon * s), out=out[..., i, 1])
        out[..., CENTER, 0], out[..., CENTER, 1] = x, y
        cos[rows], sin[rows] = c, s
    return EgoFootprint(coords, cx, cy, cos, sin)


def ego_coords(states: np.ndarray) -> np.ndarray:
    """Corners FL, RL, RR, FR and the centre of the ego box.  (N, T, ≥3) → (N, T, 5, 2)"""
    return ego_footprint(states).coords
