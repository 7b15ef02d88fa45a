"""PDMS / EPDMS sub-scores as pure batched functions over (proposals N, steps T) of simulated states.

``ego_areas``, ``comfort``, ``lane_keeping``, ``history_comfort`` and ``extended_comfort`` are
both a module and its main function; import those functions from their modules
(``from clear_data.pdm.scoring.metrics.comfort import comfort``).
"""

from clear_data.pdm.scoring.metrics.collision import (CollisionResult, ObjectBoxes, no_at_fault_collision, object_boxes,
                                              overlapping_pairs)
from clear_data.pdm.scoring.metrics.comfort import comfort_checks
from clear_data.pdm.scoring.metrics.driving_direction import driving_direction_compliance
from clear_data.pdm.scoring.areas import EgoAreas
from clear_data.pdm.scoring.footprint import EgoFootprint, ego_coords, ego_footprint
from clear_data.pdm.scoring.metrics.history_comfort import comfort_checks_v2, history_states
from clear_data.pdm.scoring.metrics.lane_keeping import beyond_line, longest_run
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.scoring.metrics.traffic_light import TlcResult, traffic_light_compliance
from clear_data.pdm.scoring.metrics.ttc import TtcResult, time_to_collision

__all__ = [
    "CollisionResult", "EgoAreas", "EgoFootprint", "ObjectBoxes", "TlcResult", "TtcResult", "beyond_line",
    "comfort_checks", "comfort_checks_v2", "driving_direction_compliance", "ego_coords", "ego_footprint",
    "ego_progress", "history_states", "longest_run", "no_at_fault_collision", "object_boxes", "overlapping_pairs",
    "time_to_collision", "traffic_light_compliance",
]
