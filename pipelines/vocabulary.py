"""Vocabulary stage: k-means of the expert futures → table ``vocabulary`` (one partition per size K).

Reruns with the same dataset and config rewrite the same bytes (seeded k-means, token-sorted input).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.tables import Dataset
from clear_data.trajectory.experts import read_expert_futures
from clear_data.trajectory.maneuvers import (
    ManeuverConfig,
    classify_maneuvers,
    maneuver_names,
)
from clear_data.trajectory.vocabulary import KMeansConfig, Vocabulary, build_vocabulary

TABLE = "vocabulary"


@dataclass(frozen=True)
class VocabularyConfig:
    dataset: Path
    size: int = 4096
    splits: tuple[str, ...] | None = None  # scenes splits to cluster; None = all
    seed: int = 0
    max_iter: int = 30
    heading_weight_m: float = 2.0
    maneuvers: ManeuverConfig = field(default_factory=ManeuverConfig)


@dataclass(frozen=True)
class VocabularySummary:
    size: int
    trajectories: int
    seconds: float
    iterations: int
    converged: bool
    inertia: float
    maneuvers: dict[str, int]

    def render(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.maneuvers.items(), key=lambda kv: -kv[1]))
        state = "converged" if self.converged else "hit max_iter"
        return (f"vocabulary: K={self.size} from {self.trajectories} expert futures in {self.seconds:.1f} s "
                f"({self.iterations} Lloyd iterations, {state}, mean sq. distance {self.inertia / self.trajectories:.3f} m²)\n"
                f"  entry maneuvers: {counts}")


def vocabulary_table(vocab: Vocabulary, member_speed0: np.ndarray, config: ManeuverConfig) -> tuple[pa.Table, np.ndarray]:
    """Rows of one vocabulary (without the ``size`` partition column) and the entries' maneuver names."""
    k = len(vocab.cluster_size)
    mean_speed0 = np.bincount(vocab.labels, weights=member_speed0, minlength=k) / vocab.cluster_size  # (K,)
    names = maneuver_names(classify_maneuvers(vocab.poses, mean_speed0, config))  # (K,)
    t = vocab.poses.shape[1]
    poses = pa.ListArray.from_arrays(
        pa.array(np.arange(0, k * t + 1, t, dtype=np.int32)),
        pa.ListArray.from_arrays(pa.array(np.arange(0, k * t * 3 + 1, 3, dtype=np.int32)), pa.array(vocab.poses.reshape(-1))),
    )
    table = pa.table({
        "entry_id": pa.array(np.arange(k, dtype=np.int64)),
        "poses": poses,
        "cluster_size": pa.array(vocab.cluster_size.astype(np.int64)),
        "mean_speed0": pa.array(mean_speed0),
        "maneuver": pa.array(names.tolist(), type=pa.string()),
    })
    return table, names


def run(config: VocabularyConfig) -> VocabularySummary:
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    experts = read_expert_futures(dataset, config.splits)
    kmeans = KMeansConfig(size=config.size, seed=config.seed, max_iter=config.max_iter, heading_weight_m=config.heading_weight_m)
    vocab = build_vocabulary(experts.poses, kmeans)
    table, names = vocabulary_table(vocab, experts.speed0, config.maneuvers)
    file = dataset.write_shard(TABLE, table, "vocabulary", {"size": str(config.size)})
    summary = VocabularySummary(config.size, len(experts), time.perf_counter() - start, vocab.iterations,
                                vocab.converged, vocab.inertia, dict(Counter(names.tolist())))
    record = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items() if k != "dataset"}
    record.update(trajectories=len(experts), iterations=vocab.iterations, converged=vocab.converged,
                  inertia=vocab.inertia, file=file.path, sha256=file.sha256)
    dataset.update_manifest(f"vocabulary_k{config.size}", record)
    return summary
