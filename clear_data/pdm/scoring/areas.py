"""Ego-area flags per proposal and step (spec §9): multiple lanes, non-drivable area, oncoming traffic.

Computed from polygon bitmasks (``drivable.contained_bits``) so the work does not grow with the
number of map polygons: a corner's lanes are one word per 64 polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.pdm import config
from clear_data.pdm.scoring.footprint import CENTER
from clear_data.pdm.spatial.drivable import DrivableIndex, contained_bits

AREA_TYPES = (config.ROADBLOCK, config.INTERSECTION, 5, config.CARPARK_AREA)  # 5 = DRIVABLE_AREA (never built)
LANE_TYPES = (config.LANE, config.LANE_CONNECTOR)


@dataclass(frozen=True)
class EgoAreas:
    multiple_lanes: np.ndarray  # (N, T) bool
    non_drivable: np.ndarray  # (N, T) bool: a corner outside every roadblock / intersection / car park
    oncoming: np.ndarray  # (N, T) bool: centre in no on-route lane or connector
    bits: np.ndarray  # (N, T, 5, W) uint64 polygons containing each footprint point (for v2 metrics)


_ROWS = 1 << 14  # (proposal, step) rows per pass: the per-corner temporaries stay in cache


def _flags(words: np.ndarray, area, lanes, route, any_word, count):
    """(R, 5[, W]) corner and centre bits → multiple lanes, non-drivable, oncoming, (R,) each."""
    covered = np.zeros(len(words), dtype=np.int64)  # corners inside some area polygon
    union = np.zeros_like(words[:, 0])  # lanes holding ≥ 1 corner
    common = ~union  # lanes holding all 4 corners
    for corner in range(CENTER):
        b = words[:, corner]
        covered += any_word(b & area)
        in_lanes = b & lanes
        union |= in_lanes
        common &= in_lanes
    return (count(union) > 1) & ~any_word(common), covered < 4, ~any_word(words[:, CENTER] & route)


def ego_areas(index: DrivableIndex, coords: np.ndarray, route_lane_ids) -> EgoAreas:
    """Flags from the 4 corners (lanes, area) and the centre (route).  coords (N, T, 5, 2)"""
    bits = contained_bits(index, coords)  # (N, T, 5, W)
    area = index.type_bits(AREA_TYPES)
    lanes = index.type_bits(LANE_TYPES)
    route = lanes & index.token_bits(route_lane_ids)
    N, T, _, W = bits.shape
    words = bits.reshape(N * T, 5, W)
    if W == 1:  # one word: drop the word axis, small-axis reductions are slow
        words, area, lanes, route = words[..., 0], area[0], lanes[0], route[0]
        any_word, count = (lambda x: x != 0), np.bitwise_count
    else:
        any_word, count = (lambda x: x.any(axis=-1)), (lambda x: np.bitwise_count(x).sum(axis=-1))
    multiple, non_drivable, oncoming = (np.empty(N * T, dtype=bool) for _ in range(3))
    for r in range(0, N * T, _ROWS):
        multiple[r:r + _ROWS], non_drivable[r:r + _ROWS], oncoming[r:r + _ROWS] = _flags(
            words[r:r + _ROWS], area, lanes, route, any_word, count)
    return EgoAreas(multiple.reshape(N, T), non_drivable.reshape(N, T), oncoming.reshape(N, T), bits)
