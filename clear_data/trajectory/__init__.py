"""Trajectory space of CLEAR's generator: maneuver labels, vocabulary (k-means), frozen PCA basis.

The torch twin of the PCA codec lives in :mod:`clear_models.nn.pca_codec` (imports torch).
"""

from clear_data.trajectory.kinematic import KinematicSample, sample_trajectories
from clear_data.trajectory.maneuvers import (
    MANEUVER_NAMES,
    Maneuver,
    ManeuverConfig,
    ManeuverFeatures,
    classify_features,
    classify_maneuvers,
    maneuver_features,
    maneuver_names,
)
from clear_data.trajectory.pca import (
    PcaBasis,
    ReconstructionErrors,
    decode,
    encode,
    fit_pca,
    pose_features,
    reconstruction_errors,
    unwrap_headings,
)
from clear_data.trajectory.vocabulary import (
    KMeansConfig,
    KMeansResult,
    Vocabulary,
    assign,
    build_vocabulary,
    kmeans,
    kmeans_plus_plus,
    trajectory_features,
)

__all__ = [
    "KMeansConfig", "KMeansResult", "KinematicSample", "MANEUVER_NAMES", "Maneuver", "ManeuverConfig", "ManeuverFeatures",
    "PcaBasis", "ReconstructionErrors", "Vocabulary", "assign", "build_vocabulary", "classify_features",
    "classify_maneuvers", "decode", "encode", "fit_pca", "kmeans", "kmeans_plus_plus", "maneuver_features",
    "maneuver_names", "pose_features", "reconstruction_errors", "sample_trajectories", "trajectory_features",
    "unwrap_headings",
]
