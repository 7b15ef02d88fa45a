"""Vocabulary stage: k-means of the expert futures → table ``vocabulary`` (one partition per size K).

Its inputs are every ingested log of the chosen splits: a changed log redoes it (and retracts
the positives built on the old vocabulary). Reruns rewrite the same bytes (seeded k-means on
token-sorted input).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.tables import Dataset, digest_json
from clear_data.trajectory.experts import read_expert_futures
from clear_data.trajectory.maneuvers import ManeuverConfig
from clear_data.trajectory.tables import VOCABULARY, vocabulary_shard, vocabulary_table
from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary


@dataclass(frozen=True)
class VocabularyConfig:
    dataset: Path
    size: int = 4096
    splits: tuple[str, ...] | None = None  # scenes splits to cluster; None = all
    seed: int = 0
    max_iter: int = 30
    heading_weight_m: float = 2.0
    maneuvers: ManeuverConfig = field(default_factory=ManeuverConfig)

    def __post_init__(self) -> None:
        if self.size < 1 or self.max_iter < 1:
            raise ConfigError(f"--size and --max-iter must be >= 1, got {self.size}, {self.max_iter}")


@dataclass(frozen=True)
class VocabularySummary:
    size: int
    trajectories: int
    seconds: float
    iterations: int
    converged: bool
    inertia: float
    maneuvers: dict[str, int]
    skipped: bool = False

    def render(self) -> str:
        if self.skipped:
            return f"vocabulary: K={self.size} already complete for these inputs"
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.maneuvers.items(), key=lambda kv: -kv[1]))
        state = "converged" if self.converged else "hit max_iter"
        return (f"vocabulary: K={self.size} from {self.trajectories} expert futures in {self.seconds:.1f} s "
                f"({self.iterations} Lloyd iterations, {state}, mean sq. distance {self.inertia / self.trajectories:.3f} m²)\n"
                f"  entry maneuvers: {counts}")


def run(config: VocabularyConfig) -> VocabularySummary:
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    logs = {log: split for log, (split, _) in log_shards(dataset).items() if config.splits is None or split in config.splits}
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested scenes{' in splits ' + str(list(config.splits)) if config.splits else ''}; "
                          f"run `{INGEST.command}` first")
    inputs = {"config": digest_json({**vars(config), "dataset": None, "maneuvers": vars(config.maneuvers)}), "code": __version__}
    for log in sorted(logs):
        inputs.update(dataset.upstream(INGEST.name, log, INGEST.command))
    shard = vocabulary_shard(config.size)
    if dataset.is_current(VOCABULARY.name, shard, inputs):
        return VocabularySummary(config.size, 0, 0.0, 0, True, 0.0, {}, skipped=True)
    experts = read_expert_futures(dataset, config.splits)
    kmeans = KMeansConfig(size=config.size, seed=config.seed, max_iter=config.max_iter, heading_weight_m=config.heading_weight_m)
    vocab = build_vocabulary(experts.poses, kmeans)
    table, names = vocabulary_table(vocab, experts.speed0, config.maneuvers)
    writer = dataset.begin(VOCABULARY.name, shard)
    writer.write("vocabulary", table, {"size": str(config.size)}, name="vocabulary")
    writer.commit(inputs, {"size": config.size, "trajectories": len(experts), "iterations": vocab.iterations,
                           "converged": vocab.converged, "inertia": vocab.inertia})
    dataset.update_manifest(f"{VOCABULARY.name}_{shard}", {"size": config.size, "seed": config.seed, "splits": config.splits})
    return VocabularySummary(config.size, len(experts), time.perf_counter() - start, vocab.iterations,
                             vocab.converged, vocab.inertia, dict(Counter(names.tolist())))
