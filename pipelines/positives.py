"""Positives stage: per scene the geometrically feasible vocabulary entries, spread by farthest-point
sampling → tables ``positives`` and ``positive_sets`` (one shard per log).

Inputs of a log's shard: its ingest shard, its metric cache and the vocabulary (by content), plus
P, the seed and the gates; any change redoes it. The gates are scored with whichever metric the
dataset has a cache for (``pdms`` when both; ``metric`` forces one). Scenes without a metric
cache go to ``failures`` (stage ``positives``) and the shard still completes.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from clear_data import __version__
from clear_data.errors import ClearDataError, ConfigError, NoDataError, SceneError
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, plan_inputs, run_shards
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.batch import scoring_context
from clear_data.pdm.versions import METRICS, MetricVersion, metric_version
from clear_data.positives.config import AdmissionThresholds, SelectionConfig
from clear_data.positives.select import select_positives
from clear_data.positives.table import SETS_TABLE, STAGE, TABLE, positive_sets_table, positives_table
from clear_data.tables import Dataset, digest_json
from clear_data.trajectory.experts import read_log_experts
from clear_data.trajectory.tables import VOCABULARY, choose_vocabulary_size, read_vocabulary, vocabulary_shard


@dataclass(frozen=True)
class PositivesConfig:
    dataset: Path
    vocabulary_size: int | None = None  # K; None = the largest vocabulary present
    max_positives: int = 32  # P
    workers: int = 1
    seed: int = 0
    progress: bool = True
    thresholds: AdmissionThresholds = field(default_factory=AdmissionThresholds)
    metric: str | None = None  # pdms | epdms; None = the metric whose cache exists (pdms when both)
    logs: frozenset[str] | None = None  # only these log shards (None = all)

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.metric is not None:
            metric_version(self.metric)

    def selection(self) -> SelectionConfig:
        return SelectionConfig(self.max_positives, self.seed, self.thresholds)


@dataclass(frozen=True)
class PositivesSummary:
    jobs: JobSummary
    metric: str
    vocabulary_size: int
    max_positives: int
    scenes: int  # scenes with a positive set (all selected logs, including ones already complete)
    mean_kept: float
    min_kept: int
    share_fewer_than_max: float
    flagged: int  # scenes with no feasible entry
    failed_scenes: int  # failures rows (stage positives)
    scenes_computed: int  # scenes scored in this run
    seconds_per_scene: float  # wall time of the computed shards / their scenes (NaN if none)

    @property
    def failed(self):
        return self.jobs.failed

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    def render(self) -> str:
        lines = [self.jobs.render([TABLE, SETS_TABLE, "failures"])]
        if self.scenes:
            lines.append(f"positives ({self.metric} gates): K={self.vocabulary_size}, P={self.max_positives}: {self.scenes} scenes, "
                         f"{self.mean_kept:.1f} positives per scene (min {self.min_kept}), "
                         f"{100 * self.share_fewer_than_max:.1f}% of scenes with fewer than {self.max_positives}, "
                         f"{self.flagged} flagged with no feasible entry")
        else:
            lines.append("positives: no scene has a positive set yet")
        if self.failed_scenes:
            lines.append(f"  {self.failed_scenes} scenes failed (table failures, stage {STAGE.name})")
        if self.scenes_computed:
            lines.append(f"  {self.scenes_computed} scenes computed, {self.seconds_per_scene:.2f} s per scene")
        return "\n".join(lines)


def choose_metric(dataset: Dataset, metric: str | None) -> MetricVersion:
    """The requested version if its cache exists, else the first version (pdms, epdms) with a complete cache."""
    candidates = [metric_version(metric)] if metric else list(METRICS.values())
    for version in candidates:
        if dataset.markers(version.cache_table):
            return version
    wanted = " or ".join(f"`{v.cache_stage.command}`" for v in candidates)
    raise NoDataError(f"{dataset.root}: positives need a metric cache; run {wanted} first")


def positives_log(shard: str, root: Path, split: str, version_name: str, vocab_size: int, selection: SelectionConfig,
                  inputs: dict, progress) -> ShardResult:
    """Positive sets of one log's scenes, committed with its marker."""
    dataset = Dataset(root)
    version = metric_version(version_name)
    start = time.perf_counter()
    vocabulary = read_vocabulary(dataset, vocab_size)
    experts = read_log_experts(dataset, split, shard)
    cache_marker = dataset.marker(version.cache_table, shard)
    has_cache = any(f.table == version.cache_table for f in cache_marker.files)
    caches = ({c.scene_token: c for c in caches_from_table(dataset.read_shard(version.cache_table, shard, {"split": split}))}
              if has_cache else {})
    sets, failures = [], []
    for token in sorted(experts):  # per scene: one batched scoring call of K + 1 trajectories
        cache = caches.get(token)
        if cache is None:
            error = SceneError(token, f"no {version.cache_table} row (see failures, stage {version.cache_table})")
            failures.append(SceneFailure(token, error))
        else:
            poses, maneuver = experts[token]
            try:
                sets.append(select_positives(cache, vocabulary, poses, maneuver, selection, version, scoring_context(cache)))
            except ClearDataError as exc:  # e.g. a non-finite expert future: recorded, the log goes on
                failures.append(SceneFailure(token, exc))
        progress(1)
    writer = dataset.begin(STAGE.name, shard)
    files = [writer.write(TABLE, positives_table(sets), {"split": split}),
             writer.write(SETS_TABLE, positive_sets_table(sets), {"split": split}),
             writer.write("failures", failures_table(shard, failures), {"stage": STAGE.name})]
    writer.commit(inputs, {"scenes": len(sets), "failed": len(failures), "metric": version.name})
    return ShardResult(shard, "done", rows={TABLE: files[0].rows, SETS_TABLE: len(sets), "failures": len(failures)},
                       extra={"scenes": len(sets), "compute_seconds": time.perf_counter() - start})


def _dispatch(shard, root, logs, version_name, vocab_size, selection, inputs, progress):
    return positives_log(shard, root, logs[shard][0], version_name, vocab_size, selection, inputs[shard], progress)


def _summary(dataset: Dataset, jobs: JobSummary, shards: list[str], logs: dict, version: MetricVersion, vocab_size: int,
             max_positives: int) -> PositivesSummary:
    kept, flagged, failed = [], 0, 0
    for shard in shards:
        if dataset.marker(STAGE.name, shard) is None:
            continue
        sets = dataset.read_shard(SETS_TABLE, shard, {"split": logs[shard][0]}, columns=["kept", "no_feasible"])
        kept.append(sets.column("kept").to_numpy())
        flagged += int(pc.sum(sets.column("no_feasible")).as_py() or 0)
        failed += dataset.read_shard("failures", shard, {"stage": STAGE.name}, columns=["scene_token"]).num_rows
    kept = np.concatenate(kept) if kept else np.zeros(0, np.int64)
    computed = jobs.done
    scenes_computed = sum(r.extra.get("scenes", 0) for r in computed)
    seconds = sum(r.seconds for r in computed)
    return PositivesSummary(
        jobs, version.name, vocab_size, max_positives, len(kept),
        float(kept.mean()) if len(kept) else float("nan"), int(kept.min()) if len(kept) else 0,
        float((kept < max_positives).mean()) if len(kept) else float("nan"), flagged, failed, scenes_computed,
        seconds / scenes_computed if scenes_computed else float("nan"))


def run(config: PositivesConfig) -> PositivesSummary:
    dataset = Dataset(config.dataset)
    selection = config.selection()
    vocab_size = choose_vocabulary_size(dataset, config.vocabulary_size)
    version = choose_metric(dataset, config.metric)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    shards = sorted(s for s in logs if config.logs is None or s in config.logs)
    vocabulary = dataset.upstream(VOCABULARY.name, vocabulary_shard(vocab_size), VOCABULARY.command)
    settings = digest_json({"metric": version.name, "selection": asdict(selection)})
    inputs, blocked = plan_inputs(shards, lambda s: {
        **dataset.upstream(INGEST.name, s, INGEST.command),
        **dataset.upstream(version.cache_table, s, version.cache_stage.command),
        **vocabulary, "config": settings, "code": __version__})
    weights = {s: dataset.marker(INGEST.name, s).extra.get("scenes", 1) for s in shards}
    jobs = run_shards(STAGE.name, _dispatch, shards, dataset.root, logs, version.name, vocab_size, selection, inputs,
                      workers=config.workers, unit="scene", weights=weights, progress=config.progress, blocked=blocked,
                      complete=lambda s: dataset.is_current(STAGE.name, s, inputs[s]))
    dataset.update_manifest(STAGE.name, {"metric": version.name, "vocabulary_size": vocab_size, **asdict(selection),
                                         "failed": {r.shard: r.error for r in jobs.failed}})
    return _summary(dataset, jobs, shards, logs, version, vocab_size, config.max_positives)
