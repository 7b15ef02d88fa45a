"""Ego-area flags per proposal and step (spec §9): multiple lanes, non-drivable area, oncoming traffic.

Computed from polygon bitmasks (``drivable.contained_bits``) so the work does not grow with the
number of map polygons: a corner's lanes are one word per 64 polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.pdm import config
from clear_data.pdm.drivable import DrivableIndex, contained_bits
from clear_data.pdm.metrics.footprint import CENTER

AREA_TYPES = (config.ROADBLOCK, config.INTERSECTION, 5, config.CARPARK_AREA)  # 5 = DRIVABLE_AREA (never built)
LANE_TYPES = (config.LANE, config.LANE_CONNECTOR)


@dataclass(frozen=True)
class EgoAreas:
    multiple_lanes: np.ndarray  # (N, T) bool
    non_drivable: np.ndarray  # (N, T) bool: a corner outside every roadblock / intersection / car park
    oncoming: np.ndarray  # (N, T) bool: centre in no on-route lane or connector
    bits: np.ndarray  # (N, T, 5, W) uint64 polygons containing each footprint point (for v2 metrics)


def ego_areas(index: DrivableIndex, coords: np.ndarray, route_lane_ids) -> EgoAreas:
    """Flags from the 4 corners (lanes, area) and the centre (route).  coords (N, T, 5, 2)"""
    bits = contained_bits(index, coords)  # (N, T, 5, W)
    area = index.type_bits(AREA_TYPES)
    lanes = index.type_bits(LANE_TYPES)
    route = lanes & index.token_bits(route_lane_ids)
    if bits.shape[-1] == 1:  # one word: drop the word axis, small-axis reductions are slow
        words, area, lanes, route = bits[..., 0], area[0], lanes[0], route[0]
        any_word, count = (lambda x: x != 0), np.bitwise_count
    else:
        words = bits
        any_word, count = (lambda x: x.any(axis=-1)), (lambda x: np.bitwise_count(x).sum(axis=-1))
    covered = np.zeros(bits.shape[:2], dtype=np.int64)  # (N, T) corners inside some area polygon
    union = np.zeros_like(words[:, :, 0])  # lanes holding ≥ 1 corner
    common = ~union  # lanes holding all 4 corners
    for corner in range(CENTER):
        b = words[:, :, corner]
        covered += any_word(b & area)
        union |= b & lanes
        common &= b & lanes
    multiple = (count(union) > 1) & ~any_word(common)
    oncoming = ~any_word(words[:, :, CENTER] & route)
    return EgoAreas(multiple, covered < 4, oncoming, bits)
