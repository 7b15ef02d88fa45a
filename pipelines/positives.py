"""Positives stage: per scene the geometrically feasible vocabulary entries, spread by farthest-point
sampling → tables ``positives`` and ``positive_sets`` (one shard per log).

Needs ingest (``scenes``), the v1 metric cache and a vocabulary. A shard is complete when its
done marker exists and records the same vocabulary content, P, seed and thresholds; any change
redoes it. Scenes without a metric cache go to ``failures`` (stage ``positives``) and the shard
still completes; a log whose metric cache has not finished fails the shard (retried on rerun).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from clear_data.errors import ClearDataError, NoDataError, SceneError
from clear_data.jobs import (
    JobSummary,
    SceneFailure,
    ShardResult,
    failures_table,
    run_shards,
)
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.batch import scoring_context
from clear_data.pdm.versions import PDMS
from clear_data.positives.config import AdmissionThresholds, SelectionConfig
from clear_data.positives.inputs import (
    choose_vocabulary_size,
    read_log_experts,
    read_vocabulary,
    vocabulary_digest,
)
from clear_data.positives.select import select_positives
from clear_data.positives.table import (
    SETS_TABLE,
    STAGE,
    TABLE,
    load_positives,
    positive_sets_table,
    positives_table,
)
from clear_data.tables import Dataset
from pipelines.metric_cache import log_shards

CACHE_TABLE = PDMS.cache_table

__all__ = ["PositivesConfig", "PositivesSummary", "load_positives", "positives_log", "run"]


@dataclass(frozen=True)
class PositivesConfig:
    dataset: Path
    vocabulary_size: int | None = None  # K; None = the largest vocabulary partition present
    max_positives: int = 32  # P
    workers: int = 1
    seed: int = 0
    progress: bool = True
    thresholds: AdmissionThresholds = field(default_factory=AdmissionThresholds)
    logs: frozenset[str] | None = None  # only these log shards (None = all)

    def selection(self) -> SelectionConfig:
        return SelectionConfig(self.max_positives, self.seed, self.thresholds)


@dataclass(frozen=True)
class PositivesSummary:
    jobs: JobSummary
    vocabulary_size: int
    max_positives: int
    scenes: int  # scenes with a positive set (all selected logs, including ones already complete)
    mean_kept: float
    min_kept: int
    share_fewer_than_max: float
    flagged: int  # scenes with no feasible entry
    failed_scenes: int  # failures rows (stage positives): no metric cache, or a named error while selecting
    scenes_computed: int  # scenes scored in this run
    seconds_per_scene: float  # wall time of the computed shards / their scenes (NaN if none)

    @property
    def failed(self) -> list[ShardResult]:
        return self.jobs.failed

    def render(self) -> str:
        lines = [self.jobs.render([TABLE, SETS_TABLE, "failures"]),
                 f"positives: K={self.vocabulary_size}, P={self.max_positives}: {self.scenes} scenes, "
                 f"{self.mean_kept:.1f} positives per scene (min {self.min_kept}), "
                 f"{100 * self.share_fewer_than_max:.1f}% of scenes with fewer than {self.max_positives}, "
                 f"{self.flagged} flagged with no feasible entry, {self.failed_scenes} failed (table failures, stage {STAGE})"]
        if self.scenes_computed:
            lines.append(f"  {self.scenes_computed} scenes computed, {self.seconds_per_scene:.2f} s per scene")
        return "\n".join(lines)


def _fingerprint(vocab_size: int, digest: str, selection: SelectionConfig) -> dict:
    return {"vocabulary_size": vocab_size, "vocabulary_sha256": digest, "max_positives": selection.max_positives,
            "seed": selection.seed, "thresholds": asdict(selection.thresholds), "metric": PDMS.name}


def _complete(dataset: Dataset, shard: str, fingerprint: dict) -> bool:
    record = dataset.done_record(STAGE, shard)
    return record is not None and record.get("config") == fingerprint


def positives_log(shard: str, dataset: Dataset, split: str, vocab_size: int, selection: SelectionConfig) -> ShardResult:
    """Positive sets of one log's scenes, written with their done marker."""
    vocabulary = read_vocabulary(dataset, vocab_size)
    fingerprint = _fingerprint(vocab_size, vocabulary_digest(vocabulary), selection)
    if _complete(dataset, shard, fingerprint):
        return ShardResult(shard, "skipped")
    cache_done = dataset.done_record(CACHE_TABLE, shard)
    if cache_done is None:
        raise NoDataError(f"log {shard}: metric cache not complete; run `clear-data metric-cache` first")
    start = time.perf_counter()
    experts = read_log_experts(dataset, split, shard)
    has_cache = any(f["table"] == CACHE_TABLE for f in cache_done["files"])
    caches = {c.scene_token: c for c in caches_from_table(dataset.read_shard(CACHE_TABLE, shard, {"split": split}))} if has_cache else {}
    sets, failures = [], []
    for token in sorted(experts):  # per scene: one batched scoring call of K + 1 trajectories
        cache = caches.get(token)
        if cache is None:
            failures.append(SceneFailure(token, SceneError(token, f"no {CACHE_TABLE} row (see failures, stage {CACHE_TABLE})")))
            continue
        poses, maneuver = experts[token]
        try:
            sets.append(select_positives(cache, vocabulary, poses, maneuver, selection, PDMS, scoring_context(cache)))
        except ClearDataError as exc:  # e.g. a non-finite expert future: recorded, the log goes on
            failures.append(SceneFailure(token, exc))
    files = [dataset.write_shard(TABLE, positives_table(sets), shard, {"split": split}),
             dataset.write_shard(SETS_TABLE, positive_sets_table(sets), shard, {"split": split}),
             dataset.write_shard("failures", failures_table(shard, failures), shard, {"stage": STAGE})]
    dataset.mark_done(STAGE, shard, files, {"config": fingerprint})
    return ShardResult(shard, "done", rows={TABLE: files[0].rows, SETS_TABLE: len(sets), "failures": len(failures)},
                       extra={"scenes": len(sets), "compute_seconds": time.perf_counter() - start})


def _dispatch(shard, root, splits, vocab_size, selection):
    return positives_log(shard, Dataset(root), splits[shard], vocab_size, selection)


def _summary(dataset: Dataset, jobs: JobSummary, shards: list[str], splits: dict[str, str], vocab_size: int,
             max_positives: int) -> PositivesSummary:
    done = [s for s in shards if s not in {r.shard for r in jobs.failed}]
    kept, flagged, failed = [], 0, 0
    for shard in done:
        sets = dataset.read_shard(SETS_TABLE, shard, {"split": splits[shard]}, columns=["kept", "no_feasible"])
        kept.append(sets.column("kept").to_numpy())
        flagged += int(pc.sum(sets.column("no_feasible")).as_py() or 0)
        failed += dataset.read_shard("failures", shard, {"stage": STAGE}, columns=["scene_token"]).num_rows
    kept = np.concatenate(kept) if kept else np.zeros(0, np.int64)
    computed = [r for r in jobs.results if r.status == "done"]
    scenes_computed = sum(r.extra.get("scenes", 0) for r in computed)
    seconds = sum(r.seconds for r in computed)
    return PositivesSummary(
        jobs, vocab_size, max_positives, len(kept),
        float(kept.mean()) if len(kept) else float("nan"), int(kept.min()) if len(kept) else 0,
        float((kept < max_positives).mean()) if len(kept) else float("nan"), flagged, failed, scenes_computed,
        seconds / scenes_computed if scenes_computed else float("nan"))


def run(config: PositivesConfig) -> PositivesSummary:
    dataset = Dataset(config.dataset)
    selection = config.selection()
    vocab_size = choose_vocabulary_size(dataset, config.vocabulary_size)
    vocabulary = read_vocabulary(dataset, vocab_size)
    fingerprint = _fingerprint(vocab_size, vocabulary_digest(vocabulary), selection)
    splits = log_shards(dataset)
    if not splits:
        raise NoDataError(f"{dataset.root}: no scenes shards; run `clear-data ingest` first")
    shards = sorted(s for s in splits if config.logs is None or s in config.logs)
    jobs = run_shards(STAGE, _dispatch, shards, dataset.root, splits, vocab_size, selection,
                      workers=config.workers, unit="log", progress=config.progress,
                      complete=lambda s: _complete(dataset, s, fingerprint))
    record = {**fingerprint, "failed": {r.shard: r.error for r in jobs.failed}}
    dataset.update_manifest(STAGE, record)
    return _summary(dataset, jobs, shards, splits, vocab_size, config.max_positives)
