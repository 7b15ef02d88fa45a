"""One scene's pool: every scheme's candidates, their scores, the scheme statistics and k_opt.

All candidates of the scene and the expert are scored in one batched call per metric, with one
scoring context per scene; the scorer treats proposals independently except for EP, which pairs
each with the PDM-Closed reference, so the expert riding in the batch changes nobody's score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from clear_data.errors import SceneError
from clear_data.pdm.scoring.evaluate import score_candidates
from clear_data.pdm.versions import MetricVersion
from clear_data.pools.generator import Generator
from clear_data.pools.labels import KOptRule, SchemeStats, k_opt, scheme_geometry, scheme_stats, scheme_values, tie_values
from clear_data.pools.metrics import column, score_columns
from clear_data.pools.schemes import SchemeGrid, scheme_seed


@dataclass(frozen=True)
class MetricLabels:
    """One metric's view of a scene's pool."""

    stats: SchemeStats  # (S,) fields
    values: np.ndarray  # (S,) the k_opt rule's value per scheme
    k_opt: int  # scheme id
    expert: dict[str, np.ndarray]  # column → (1,) the expert's score and provenance


@dataclass(frozen=True)
class ScenePool:
    """M = grid.total_candidates candidates, grouped by scheme id (``scheme_index`` ascending)."""

    scene_token: str
    num_positives: int  # positives the generator read (0 for one that reads none)
    seeds: np.ndarray  # (S,) int64 per-scheme seeds
    scheme_index: np.ndarray  # (M,) int64
    candidate_index: np.ndarray  # (M,) int64 position within its scheme
    poses: np.ndarray  # (M, 8, 3)
    anchor: np.ndarray  # (M,) int64
    latent: np.ndarray  # (M, D)
    scores: dict[str, np.ndarray]  # column → (M,)
    diversity: np.ndarray  # (S,) m
    expert_distance: np.ndarray  # (S,) m
    labels: dict[str, MetricLabels]  # metric name → labels


def build_pool(token: str, scene: Any, expert: np.ndarray, generator: Generator, grid: SchemeGrid, seed: int,
               metrics: Sequence[MetricVersion], caches: Mapping[str, Any], rule: KOptRule, human_filter: bool = True,
               contexts: Mapping[str, Any] | None = None) -> ScenePool:
    """Generate, score and label one scene's pool.

    ``scene``: the generator's input for this scene; ``expert`` (8, 3): the logged future, scored
    beside the pool and measured against, never handed to the generator. ``caches``: metric name
    → that scene's cache; ``contexts``: metric name → its scoring context when the caller has one.
    """
    schemes = grid.schemes
    _, sizes = grid.scheme_arrays()
    seeds = np.array([scheme_seed(seed, generator.name, token, s) for s in schemes], dtype=np.int64)
    parts = [generator.generate(scene, s.alpha, s.n, int(sd)) for s, sd in zip(schemes, seeds)]  # one call per scheme
    poses = np.concatenate([p.poses for p in parts])  # (M, 8, 3)
    if len(poses) != grid.total_candidates:
        raise SceneError(token, f"generator {generator.name!r} returned {len(poses)} candidates, "
                         f"grid needs {grid.total_candidates}")
    scheme_index = np.repeat(np.arange(len(schemes), dtype=np.int64), sizes)  # (M,)
    candidate_index = np.concatenate([np.arange(n, dtype=np.int64) for n in sizes])  # (M,)
    expert = np.asarray(expert, dtype=np.float64)
    batch = np.concatenate([poses, expert[None]])  # (M + 1, 8, 3): the expert rides last
    m = len(poses)
    scores: dict[str, np.ndarray] = {}
    labels: dict[str, MetricLabels] = {}
    for metric in metrics:
        context = (contexts or {}).get(metric.name)
        record = score_candidates(metric, caches[metric.name], batch, human_filter=human_filter, context=context)
        scores.update(score_columns(metric, record, slice(0, m)))
        expert_scores = score_columns(metric, record, slice(m, m + 1))
        stats = scheme_stats(scores[column(metric, metric.name)], scores[column(metric, "nc")],
                             scores[column(metric, "dac")], scheme_index, len(schemes))
        values = scheme_values(stats, sizes, rule)
        labels[metric.name] = MetricLabels(stats, values, int(k_opt(values, sizes, rule.tie_tolerance, tie_values(stats, rule))), expert_scores)
    diversity, expert_distance = scheme_geometry(poses, expert, scheme_index, sizes)
    return ScenePool(token, getattr(scene, "num_positives", 0), seeds, scheme_index, candidate_index, poses,
                     np.concatenate([p.anchor for p in parts]), np.concatenate([p.latent for p in parts]),
                     scores, diversity, expert_distance, labels)
