"""Metric cache: per scene the PDM-Closed reference, centreline, route, drivable map and 10 Hz
ground-truth observation, as table ``metric_cache_<version>`` (one shard per log).

Scenes that cannot be cached (e.g. a route that is not on the map) go to ``failures``; the
shard still completes, so a rerun does not retry them unless the shard is redone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clear_data.errors import ClearDataError, NoDataError
from clear_data.jobs import (
    JobSummary,
    SceneFailure,
    ShardResult,
    failures_table,
    run_shards,
)
from clear_data.maps.api import load_map_api
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.cache.table import caches_to_table
from clear_data.pdm.versions import metric_version
from clear_data.tables import Dataset


@dataclass(frozen=True)
class MetricCacheConfig:
    dataset: Path
    version: str = "pdms"
    workers: int = 1
    logs: frozenset[str] | None = None  # only these log shards (None = all)
    progress: bool = True


def log_shards(dataset: Dataset) -> dict[str, str]:
    """log name → split of every ingested scenes shard."""
    shards = {}
    for path in dataset.files("scenes"):
        split = path.parent.name.split("=", 1)[1]
        shards[path.stem] = split
    return shards


def stage_name(version: str) -> str:
    return metric_version(version).cache_table


def cache_log(shard: str, dataset: Dataset, split: str, version: str) -> ShardResult:
    metric = metric_version(version)
    table = stage = metric.cache_table
    if dataset.done_record(stage, shard) is not None:
        return ShardResult(shard, "skipped")
    caches, failures = [], []
    for scene in log_scene_inputs(dataset, split, shard):
        try:
            caches.append(metric.build_cache(scene, load_map_api(dataset, scene.map_location))[0])
        except ClearDataError as exc:
            failures.append(SceneFailure(scene.token, exc))
    files = [dataset.write_shard(table, caches_to_table(caches, table), shard, {"split": split})] if caches else []
    files.append(dataset.write_shard("failures", failures_table(shard, failures), shard, {"stage": stage}))
    dataset.mark_done(stage, shard, files)
    return ShardResult(shard, "done", rows={table: len(caches), "failures": len(failures)})


def _dispatch(shard, root, splits, version):
    return cache_log(shard, Dataset(root), splits[shard], version)


def run(config: MetricCacheConfig) -> JobSummary:
    metric_version(config.version)  # a named error for an unknown version
    dataset = Dataset(config.dataset)
    splits = log_shards(dataset)
    if not splits:
        raise NoDataError(f"{dataset.root}: no scenes shards; run `clear-data ingest` first")
    shards = sorted(s for s in splits if config.logs is None or s in config.logs)
    summary = run_shards(stage_name(config.version), _dispatch, shards, dataset.root, splits, config.version,
                         workers=config.workers, unit="log", progress=config.progress,
                         complete=lambda s: dataset.done_record(stage_name(config.version), s) is not None)
    dataset.update_manifest(stage_name(config.version), {"version": config.version, "failed": {r.shard: r.error for r in summary.failed}})
    return summary
