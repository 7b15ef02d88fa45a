"""Vocabulary stage: k-means of the expert futures, or an imported vocabulary file → table
``vocabulary`` (one partition per size K).

k-means: fitted on the expert futures of the generative logs (``clear_data.splits``; a new split
redoes it) of the chosen NAVSIM splits; its inputs are those logs: a changed log redoes it (and
retracts the positives and vocabulary scores built on the old vocabulary). ``--import FILE``: the
file (by sha256) is the input; GTRS/ZTRS ``traj_final/{K}.npy`` (10 Hz), WoTE/Hydra anchors
(2 Hz) and plain ``.npy`` / ``.parquet`` (``clear_data.trajectory.imports``) become the size-K
vocabulary, replacing any other size-K one. Reruns rewrite the same bytes.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.splits import read_splits
from clear_data.tables import Dataset, digest_json, load_schema, sha256_file
from clear_data.trajectory.experts import read_expert_futures
from clear_data.trajectory.imports import read_vocabulary_file
from clear_data.trajectory.maneuvers import ManeuverConfig
from clear_data.trajectory.tables import VOCABULARY, imported_vocabulary_table, vocabulary_shard, vocabulary_table
from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary


@dataclass(frozen=True)
class VocabularyConfig:
    dataset: Path
    size: int | None = 4096  # K; with import_file: None (the file's K) or a K the file must have
    splits: tuple[str, ...] | None = None  # scenes splits to cluster; None = all
    seed: int = 0
    max_iter: int = 30
    heading_weight_m: float = 2.0
    maneuvers: ManeuverConfig = field(default_factory=ManeuverConfig)
    import_file: Path | None = None  # --import: read this vocabulary instead of clustering
    hz: int | None = None  # --hz: the import's pose rate (None: inferred from its pose count)

    def __post_init__(self) -> None:
        if (self.size is not None and self.size < 1) or self.max_iter < 1:
            raise ConfigError(f"--size and --max-iter must be >= 1, got {self.size}, {self.max_iter}")
        if self.size is None and self.import_file is None:
            raise ConfigError("--size is needed unless --import names a vocabulary file")
        if self.hz is not None and self.import_file is None:
            raise ConfigError("--hz describes an --import file; give --import FILE too")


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
    source: str = "kmeans"
    source_hz: int = 2

    def render(self) -> str:
        if self.skipped:
            return f"vocabulary: K={self.size} already complete for these inputs"
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.maneuvers.items(), key=lambda kv: -kv[1]))
        if self.source != "kmeans":
            rate = ("goal points (t = 4 s): goal-DAC labels only" if self.source_hz == 0 else
                    f"{self.source_hz} Hz source, scored at {self.source_hz} Hz")
            return (f"vocabulary: K={self.size} {self.source} ({rate}) in {self.seconds:.1f} s\n  entry maneuvers: {counts}")
        state = "converged" if self.converged else "hit max_iter"
        return (f"vocabulary: K={self.size} from {self.trajectories} expert futures of the generative logs in {self.seconds:.1f} s "
                f"({self.iterations} Lloyd iterations, {state}, mean sq. distance {self.inertia / self.trajectories:.3f} m²)\n"
                f"  entry maneuvers: {counts}")


def _settings(config: VocabularyConfig) -> str:
    return digest_json({**vars(config), "dataset": None, "import_file": None, "maneuvers": vars(config.maneuvers),
                        "schema": load_schema("vocabulary").version})


def run_import(config: VocabularyConfig) -> VocabularySummary:
    """``--import FILE``: the file's entries as the size-K vocabulary (K from the file)."""
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    path = Path(config.import_file)
    vocab = read_vocabulary_file(path, config.hz)
    size = len(vocab)
    if config.size is not None and config.size != size:
        raise ConfigError(f"--size {config.size}: {path} holds {size} entries")
    inputs = {f"file:{path.name}": sha256_file(path), "config": _settings(replace(config, size=size, hz=vocab.source_hz)),
              "code": __version__}
    shard = vocabulary_shard(size)
    if dataset.is_current(VOCABULARY.name, shard, inputs):
        return VocabularySummary(size, 0, 0.0, 0, True, 0.0, {}, skipped=True)
    table, names = imported_vocabulary_table(vocab, config.maneuvers)
    writer = dataset.begin(VOCABULARY.name, shard)
    writer.write("vocabulary", table, {"size": str(size)}, name="vocabulary")
    writer.commit(inputs, {"size": size, "source": vocab.source, "source_hz": vocab.source_hz})
    dataset.update_manifest(f"{VOCABULARY.name}_{shard}", {"size": size, "source": vocab.source, "source_hz": vocab.source_hz,
                                                          "file": str(path.resolve())})
    return VocabularySummary(size, 0, time.perf_counter() - start, 0, True, 0.0, dict(Counter(names.tolist())),
                             source=vocab.source, source_hz=vocab.source_hz)


def run(config: VocabularyConfig) -> VocabularySummary:
    if config.import_file is not None:
        return run_import(config)
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    roles = read_splits(dataset)
    generative = set(roles.require(dataset.root, "generative"))
    logs = {log: split for log, (split, _) in log_shards(dataset).items()
            if (config.splits is None or split in config.splits) and log in generative}
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested generative logs{' in splits ' + str(list(config.splits)) if config.splits else ''}; "
                          f"run `{INGEST.command}` first")
    inputs = {"config": _settings(config), "splits": roles.fingerprint, "code": __version__}
    for log in sorted(logs):
        inputs.update(dataset.upstream(INGEST.name, log, INGEST.command))
    shard = vocabulary_shard(config.size)
    if dataset.is_current(VOCABULARY.name, shard, inputs):
        return VocabularySummary(config.size, 0, 0.0, 0, True, 0.0, {}, skipped=True)
    experts = read_expert_futures(dataset, config.splits, logs=sorted(logs))
    kmeans = KMeansConfig(size=config.size, seed=config.seed, max_iter=config.max_iter, heading_weight_m=config.heading_weight_m)
    vocab = build_vocabulary(experts.poses, kmeans)
    table, names = vocabulary_table(vocab, experts.speed0, config.maneuvers)
    writer = dataset.begin(VOCABULARY.name, shard)
    writer.write("vocabulary", table, {"size": str(config.size)}, name="vocabulary")
    writer.commit(inputs, {"size": config.size, "trajectories": len(experts), "iterations": vocab.iterations,
                           "converged": vocab.converged, "inertia": vocab.inertia, "source": "kmeans",
                           "splits": roles.fingerprint, "logs": len(logs)})
    dataset.update_manifest(f"{VOCABULARY.name}_{shard}", {"size": config.size, "seed": config.seed, "splits": config.splits})
    return VocabularySummary(config.size, len(experts), time.perf_counter() - start, vocab.iterations,
                             vocab.converged, vocab.inertia, dict(Counter(names.tolist())))
