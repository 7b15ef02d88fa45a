"""Records of the positives stage: vocabulary entries in, per-scene positive sets out.

``ScenePositives`` is what the next stage (pools) reads back; ``PositiveSet`` is the full result of
one scene, with the sub-scores that admitted each entry and the counts behind the flags.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from clear_data.errors import ShapeError

SCORE_FIELDS = ("nc", "dac", "ddc", "ep", "ttc", "score", "progress_m")


def _require(where: str, name: str, value: np.ndarray, shape: tuple[int | None, ...]) -> None:
    ok = value.ndim == len(shape) and all(e is None or e == s for e, s in zip(shape, value.shape))
    if not ok:
        raise ShapeError(f"{where}: {name} must have shape {shape}, got {value.shape}")


@dataclass(frozen=True)
class VocabularyEntries:
    """One vocabulary partition: entry_id (K,) int64, poses (K, 8, 3) ego frame, maneuver (K,) str."""

    entry_id: np.ndarray
    poses: np.ndarray
    maneuver: np.ndarray

    def __post_init__(self) -> None:
        k = len(self.entry_id)
        _require("vocabulary", "poses", self.poses, (k, 8, 3))
        _require("vocabulary", "maneuver", self.maneuver, (k,))
        if not np.isfinite(self.poses).all():
            raise ShapeError("vocabulary: non-finite poses")

    def __len__(self) -> int:
        return len(self.entry_id)


@dataclass(frozen=True)
class AdmissionScores:
    """The sub-scores both metric versions share, and the aggregate, of M trajectories of one scene, (M,) each."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ep: np.ndarray
    ttc: np.ndarray
    score: np.ndarray  # PDMS (v1.1) or EPDMS (v2)
    progress_m: np.ndarray

    @classmethod
    def of(cls, scores) -> "AdmissionScores":
        """From a ``CandidateScores`` of either version (its aggregate is the ``score``)."""
        return cls(**{name: np.asarray(scores[scores.version if name == "score" else name], np.float64)
                      for name in SCORE_FIELDS})

    def take(self, rows) -> "AdmissionScores":
        return AdmissionScores(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def __len__(self) -> int:
        return len(self.nc)


@dataclass(frozen=True)
class PositiveSet:
    """One scene's outcome: P kept positives in FPS order (P may be 0) and the expert anchor.

    ``fps_distance`` (P,) is each pick's mean waypoint distance to the picks before it (NaN at rank 0);
    ``cover_radius`` is the largest distance of any feasible entry to its nearest pick (NaN if none).
    ``rejected`` counts entries failing each gate (nc, dac, ddc, progress); gates overlap.
    """

    metric: str  # the metric version that scored the gates
    scene_token: str
    log_name: str
    vocabulary_size: int
    max_positives: int
    entry_id: np.ndarray  # (P,) int64
    poses: np.ndarray  # (P, 8, 3)
    maneuver: np.ndarray  # (P,) str
    fps_distance: np.ndarray  # (P,) m
    scores: AdmissionScores  # (P,)
    feasible_count: int
    rejected: tuple[int, int, int, int]
    cover_radius: float
    expert_poses: np.ndarray  # (8, 3)
    expert_maneuver: str
    expert_scores: AdmissionScores  # (1,)
    expert_feasible: bool

    def __post_init__(self) -> None:
        p = len(self.entry_id)
        where = f"positives of scene {self.scene_token}"
        _require(where, "poses", self.poses, (p, 8, 3))
        _require(where, "expert_poses", self.expert_poses, (8, 3))
        if len(self.maneuver) != p or len(self.fps_distance) != p or len(self.scores) != p:
            raise ShapeError(f"{where}: {p} entries but {len(self.maneuver)} maneuvers, "
                             f"{len(self.fps_distance)} distances, {len(self.scores)} scores")

    @property
    def kept(self) -> int:
        return len(self.entry_id)


@dataclass(frozen=True)
class ScenePositives:
    """The positive attractors of one scene as the generator needs them.

    ``poses`` (P, 8, 3) float64 in FPS order (P = 0 for a flagged scene), ``expert`` (8, 3),
    ``entry_ids`` (P,) int64 vocabulary ids, ``maneuver`` (P,) str (object array).
    """

    scene_token: str
    poses: np.ndarray
    expert: np.ndarray
    entry_ids: np.ndarray
    maneuver: np.ndarray

    def __post_init__(self) -> None:
        p = len(self.entry_ids)
        where = f"positives of scene {self.scene_token}"
        _require(where, "poses", self.poses, (p, 8, 3))
        _require(where, "expert", self.expert, (8, 3))
        _require(where, "maneuver", self.maneuver, (p,))

    def __len__(self) -> int:
        return len(self.entry_ids)
