"""Metric cache: per scene the PDM-Closed reference, centreline, route, drivable map and 10 Hz
ground-truth observation, as table ``metric_cache_<version>`` (one shard per log).

Scenes that cannot be cached (e.g. a route that is not on the map) go to ``failures``; the
shard still completes, so a rerun does not retry them unless the shard is redone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clear_data.errors import ClearDataError, NoDataError
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, run_shards
from clear_data.maps.api import load_map_api
from clear_data.pdm.config import PRESETS
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.cache.metric_cache import build_metric_cache, caches_to_table
from clear_data.pdm.cache.metric_cache_v2 import build_metric_cache_v2, caches_v2_to_table
from clear_data.tables import Dataset

# metric version → (builder, rows → table, table name); v1 and v2 caches coexist, named by version
BUILDERS = {
    "navsim_v1": (build_metric_cache, caches_to_table, "metric_cache_v1"),
    "navsim_v2": (build_metric_cache_v2, caches_v2_to_table, "metric_cache_v2"),
}


@dataclass(frozen=True)
class MetricCacheConfig:
    dataset: Path
    version: str = "navsim_v1"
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
    return f"metric_cache_{version}"


def cache_log(shard: str, dataset: Dataset, split: str, version: str) -> ShardResult:
    build, to_table, table = BUILDERS[version]
    stage = stage_name(version)
    if dataset.done_record(stage, shard) is not None:
        return ShardResult(shard, "skipped")
    config = PRESETS[version]
    caches, failures = [], []
    for scene in log_scene_inputs(dataset, split, shard):
        try:
            caches.append(build(scene, load_map_api(dataset, scene.map_location), config)[0])
        except ClearDataError as exc:
            failures.append(SceneFailure(scene.token, exc))
    files = [dataset.write_shard(table, to_table(caches), shard, {"split": split})] if caches else []
    files.append(dataset.write_shard("failures", failures_table(shard, failures), shard, {"stage": stage}))
    dataset.mark_done(stage, shard, files)
    return ShardResult(shard, "done", rows={table: len(caches), "failures": len(failures)})


def _dispatch(shard, root, splits, version):
    return cache_log(shard, Dataset(root), splits[shard], version)


def run(config: MetricCacheConfig) -> JobSummary:
    if config.version not in BUILDERS:
        raise NoDataError(f"unknown metric version {config.version!r}; have {sorted(BUILDERS)}")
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
