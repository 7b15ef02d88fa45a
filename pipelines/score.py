"""``clear-data score``: PDM-score a parquet file of candidate trajectories.

Ingests the logs and builds the metric cache as needed (both resumable, so a second call reuses
them), scores every scene's candidates in one batched call, and writes the output file
atomically, validated against its declared schema. Malformed input fails before any work.
``--metric pdms`` is NAVSIM v1.1; ``--metric epdms`` is the NAVSIM v2 one-stage EPDMS.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds

from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import parallel_map
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.candidates import Candidates, check_known_scenes, read_candidates
from clear_data.pdm.scoring.evaluate import CandidateScores, previous_frame, score_candidates, with_extended_comfort
from clear_data.pdm.scoring.table import scores_table
from clear_data.pdm.versions import metric_version
from clear_data.tables import Dataset, write_parquet
from pipelines import ingest, metric_cache


@dataclass(frozen=True)
class ScoreConfig:
    candidates: Path
    out: Path
    navsim_logs: Path | None = None
    maps_root: Path | None = None
    dataset: Path | None = None  # reuse an ingested dataset (and its metric cache)
    workers: int = 1
    metric: str = "pdms"
    human_filter: bool = True  # epdms only
    ec_pairs: str | None = None  # epdms only: "same-id" pairs candidate k with candidate k of the preceding scene
    progress: bool = True

    def __post_init__(self) -> None:
        version = metric_version(self.metric)
        if self.ec_pairs not in (None, "same-id"):
            raise ConfigError(f"--ec-pairs must be 'same-id', got {self.ec_pairs!r}")
        if self.ec_pairs and not version.extended_comfort:
            raise ConfigError(f"--ec-pairs: {version.label} has no extended comfort (use --metric epdms)")
        if not self.human_filter and not version.human_filter:
            raise ConfigError(f"--human-filter: {version.label} has no human penalty filter (use --metric epdms)")


def default_dataset_dir(config: ScoreConfig) -> Path:
    """A cache dataset next to the output, keyed by the input folders."""
    key = hashlib.sha256(f"{Path(config.navsim_logs).resolve()}|{Path(config.maps_root).resolve()}".encode()).hexdigest()[:16]
    return Path(config.out).resolve().parent / ".clear_data_cache" / key


def prepare_dataset(config: ScoreConfig) -> tuple[Dataset, str]:
    """The dataset to score against, and a line saying where it is (the hidden cache when ingested here)."""
    if config.dataset is not None:
        return Dataset(config.dataset), f"dataset {config.dataset}"
    if config.navsim_logs is None or config.maps_root is None:
        raise NoDataError("score needs --navsim-logs and --maps-root, or --dataset")
    dataset = Dataset(default_dataset_dir(config))
    summary = ingest.run(ingest.IngestConfig(config.navsim_logs, config.maps_root, dataset.root,
                                             workers=config.workers, progress=config.progress))
    failed = f"; {len(summary.failed_logs)} logs failed to ingest" if summary.failed_logs else ""
    return dataset, f"logs ingested into {dataset.root} (reused next time){failed}"


@dataclass(frozen=True)
class ScoreSummary:
    table: pa.Table
    out: Path
    metric: str
    where: str  # the dataset scored against
    seconds: float

    @property
    def valid(self) -> np.ndarray:
        return np.asarray(self.table.column("valid"))

    @property
    def exit_code(self) -> int:
        return 0 if self.valid.all() else 1

    def render(self) -> str:
        valid = self.valid
        values = self.table.column(self.metric).to_numpy(zero_copy_only=False)
        mean = f"{np.nanmean(values):.4f}" if valid.any() else "n/a"
        lines = [f"score: {len(valid)} candidates, {int(valid.sum())} scored in {self.seconds:.1f} s, mean {self.metric} {mean} "
                 f"→ {self.out}", f"  {self.where}"]
        if not valid.all():
            lines.append(f"  {int((~valid).sum())} candidates not scored: their scene failed (column error)")
        return "\n".join(lines)


@dataclass(frozen=True)
class LogJob:
    log: str
    split: str
    rows: np.ndarray  # rows of the input file
    candidates: Candidates
    prev_scene: dict[str, str]  # scene → preceding adjacent scene (EC pairing)


def _score_log(job: LogJob, root: Path, config: ScoreConfig) -> list[tuple[np.ndarray, CandidateScores]]:
    """Scores of one log's candidates; the returned rows index the input file."""
    version = metric_version(config.metric)
    caches = caches_from_table(Dataset(root).read_shard(version.cache_table, job.log, {"split": job.split}))
    scored = {}
    for cache in caches:  # scenes in time order within the log
        rows = job.candidates.rows_of(cache.scene_token)
        if not len(rows):
            continue
        poses, ids = job.candidates.poses[rows], job.candidates.candidate_id[rows]
        scores = score_candidates(version, cache, poses, human_filter=config.human_filter)
        prev = job.prev_scene.get(cache.scene_token)
        if config.ec_pairs == "same-id" and prev in scored:
            prev_scores, prev_ids = scored[prev][1], scored[prev][2]
            scores = with_extended_comfort(version, scores, previous_frame(prev_scores, prev_ids, ids))
        scored[cache.scene_token] = (job.rows[rows], scores, ids)
    return [(rows, scores) for rows, scores, _ in scored.values()]


def score_in_dataset(candidates: Candidates, dataset: Dataset, config: ScoreConfig, source: str) -> pa.Table:
    """Scores of ``candidates`` against ``dataset``, as the output table (not written; ``source`` names them in errors).

    Builds the metric cache of the logs the candidates touch (resumable), scores each log's scenes
    in time order (EC pairs need the preceding scene first) and keeps a row for every candidate:
    a scene that failed its metric cache keeps ``valid`` false and the error. Shared by ``score``
    and ``evaluate``; ``config.candidates`` is not read here.
    """
    version = metric_version(config.metric)
    scenes = dataset.read("scenes", columns=["scene_token", "log_name", "split", "prev_scene_token"]).to_pylist()
    check_known_scenes(candidates, {s["scene_token"] for s in scenes}, source)
    wanted = set(candidates.scene_token.tolist())
    logs = {s["log_name"]: s["split"] for s in scenes if s["scene_token"] in wanted}
    summary = metric_cache.run(metric_cache.MetricCacheConfig(dataset.root, version.name, config.workers,
                                                              frozenset(logs), config.progress))
    failed_logs = {r.shard: r.error for r in summary.failed}
    errors = {s["scene_token"]: failed_logs[s["log_name"]] for s in scenes if s["log_name"] in failed_logs}
    if dataset.has_table("failures"):
        stage = version.cache_table
        errors.update({r["scene_token"]: r["error"] for r in dataset.read("failures", filter=ds.field("stage") == stage).to_pylist()})
    scene_log = {s["scene_token"]: s["log_name"] for s in scenes}
    row_log = np.array([scene_log[t] for t in candidates.scene_token], dtype=object)
    prev_scene = {s["scene_token"]: s["prev_scene_token"] for s in scenes if s["prev_scene_token"]}
    jobs = []
    for log in sorted(set(logs) - set(failed_logs)):
        rows = np.flatnonzero(row_log == log)
        subset = Candidates(candidates.scene_token[rows], candidates.candidate_id[rows], candidates.poses[rows])
        jobs.append(LogJob(log, logs[log], rows, subset, prev_scene))
    per_log = parallel_map(_score_log, jobs, dataset.root, config, workers=config.workers, desc="score",
                           unit="log", progress=config.progress)
    results = [item for chunk in per_log for item in chunk]
    return scores_table(version, candidates, results, errors, str(config.out))


def run(config: ScoreConfig) -> ScoreSummary:
    start = time.perf_counter()
    version = metric_version(config.metric)
    candidates = read_candidates(config.candidates)
    dataset, where = prepare_dataset(config)
    table = score_in_dataset(candidates, dataset, config, str(config.candidates))
    write_parquet(table, Path(config.out))
    return ScoreSummary(table, Path(config.out), version.name, where, time.perf_counter() - start)
