"""One scene's positive set: score the whole vocabulary once, gate, then farthest-point sample.

The vocabulary and the expert are scored in one batched ``score_candidates`` call (K + 1
candidates, expert last). EP pairs each candidate with the PDM-Closed reference only, so adding
the expert to the batch does not change any entry's scores.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ShapeError
from clear_data.pdm.cache.metric_cache import MetricCache
from clear_data.pdm.scoring.batch import ScoringContext
from clear_data.pdm.scoring.evaluate import score_candidates
from clear_data.pdm.versions import PDMS, MetricVersion
from clear_data.positives.config import AdmissionThresholds, SelectionConfig
from clear_data.positives.records import AdmissionScores, PositiveSet, VocabularyEntries
from clear_data.positives.sampling import farthest_point_sampling, scene_rng

GATES = ("nc", "dac", "ddc", "progress")


def admission_gates(scores: AdmissionScores, thresholds: AdmissionThresholds) -> np.ndarray:
    """(4, M) bool: passes the nc, dac, ddc and progress gate (rows in ``GATES`` order)."""
    return np.stack([
        scores.nc >= thresholds.min_nc,
        scores.dac >= thresholds.min_dac,
        scores.ddc >= thresholds.min_ddc,
        scores.progress_m > thresholds.min_progress_m,
    ])  # NaN fails every gate


def select_positives(cache: MetricCache, vocabulary: VocabularyEntries, expert: np.ndarray, expert_maneuver: str,
                     config: SelectionConfig = SelectionConfig(), version: MetricVersion = PDMS,
                     context: ScoringContext | None = None) -> PositiveSet:
    """Positive set of the scene of ``cache``; ``expert`` (8, 3) is its future in the ego frame."""
    expert = np.asarray(expert, dtype=np.float64)
    if expert.shape != (8, 3) or not np.isfinite(expert).all():
        raise ShapeError(f"positives of scene {cache.scene_token}: expert must be finite (8, 3), got {expert.shape}")
    k = len(vocabulary)
    batch = np.concatenate([vocabulary.poses, expert[None]])  # (K + 1, 8, 3)
    scores = AdmissionScores.of(score_candidates(version, cache, batch, context=context))  # (K + 1,)
    gates = admission_gates(scores, config.thresholds)  # (4, K + 1)
    admitted = gates.all(axis=0)  # (K + 1,)
    feasible = np.flatnonzero(admitted[:k])  # (F,) ascending entry order
    if len(feasible):
        start = int(scene_rng(config.seed, cache.scene_token).integers(len(feasible)))
        picks, radii, cover = farthest_point_sampling(vocabulary.poses[feasible], config.max_positives, start)
        rows = feasible[picks]  # (P,) vocabulary rows
    else:
        rows, radii, cover = np.zeros(0, np.int64), np.zeros(0), np.nan
    rejected = (~gates[:, :k]).sum(axis=1)  # (4,)
    return PositiveSet(
        metric=version.name,
        scene_token=cache.scene_token,
        log_name=cache.log_name,
        vocabulary_size=k,
        max_positives=config.max_positives,
        entry_id=vocabulary.entry_id[rows].astype(np.int64),
        poses=vocabulary.poses[rows],
        maneuver=vocabulary.maneuver[rows],
        fps_distance=radii,
        scores=scores.take(rows),
        feasible_count=len(feasible),
        rejected=tuple(int(r) for r in rejected),
        cover_radius=cover,
        expert_poses=expert,
        expert_maneuver=str(expert_maneuver),
        expert_scores=scores.take(np.array([k])),
        expert_feasible=bool(admitted[k]),
    )
