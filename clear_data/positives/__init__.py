"""Geometric positive sets S_geom: feasible vocabulary entries per scene, spread by farthest-point sampling."""

from clear_data.positives.config import AdmissionThresholds, SelectionConfig
from clear_data.positives.records import AdmissionScores, PositiveSet, ScenePositives, VocabularyEntries
from clear_data.positives.sampling import farthest_point_sampling, mean_waypoint_distance, scene_rng
from clear_data.positives.select import GATES, admission_gates, select_positives
from clear_data.positives.table import load_positives, positive_sets_table, positives_table, scene_positives_from_table

__all__ = [
    "AdmissionScores", "AdmissionThresholds", "GATES", "PositiveSet", "ScenePositives", "SelectionConfig",
    "VocabularyEntries", "admission_gates", "farthest_point_sampling", "load_positives", "mean_waypoint_distance",
    "positive_sets_table", "positives_table", "scene_positives_from_table", "scene_rng", "select_positives",
]
