"""Metric cache: per scene the PDM-Closed reference, centreline, route, drivable map and 10 Hz
ground-truth observation, as table ``metric_cache_v1`` (``--version pdms``) or ``metric_cache_v2``
(``--version epdms``), one shard per log.

A shard's inputs are its log's ingest shard and its map location's shard: either changing redoes
it. Scenes that cannot be cached (e.g. a route that is not on the map) go to ``failures``; the
shard still completes, so a rerun does not retry them unless an input changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ClearDataError, ConfigError, NoDataError
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, plan_inputs, run_shards
from clear_data.maps.api import MapCache
from clear_data.maps.stage import INGEST_MAPS
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.cache.table import caches_to_table
from clear_data.pdm.versions import MetricVersion, metric_version
from clear_data.tables import Dataset


@dataclass(frozen=True)
class MetricCacheConfig:
    dataset: Path
    version: str = "pdms"  # pdms | epdms (aliases navsim_v1, navsim_v2)
    workers: int = 1
    logs: frozenset[str] | None = None  # only these log shards (None = all)
    progress: bool = True

    def __post_init__(self) -> None:
        metric_version(self.version)  # a named error for an unknown version
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")


def cache_inputs(dataset: Dataset, version: MetricVersion, log: str, location: str) -> dict[str, str]:
    """What a log's cache is built from: its ingest shard and its map location's shard."""
    return {**dataset.upstream(INGEST.name, log, INGEST.command),
            **dataset.upstream(INGEST_MAPS.name, location, INGEST_MAPS.command),
            "config": version.name, "code": __version__}


def cache_log(shard: str, root: Path, split: str, version_name: str, inputs: dict, progress) -> ShardResult:
    version = metric_version(version_name)
    dataset = Dataset(root)
    maps = MapCache(dataset)
    caches, failures = [], []
    for scene in log_scene_inputs(dataset, split, shard):
        try:
            caches.append(version.build_cache(scene, maps.get(scene.map_location))[0])
        except ClearDataError as exc:
            failures.append(SceneFailure(scene.token, exc))
        progress(1)
    writer = dataset.begin(version.cache_table, shard)
    if caches:
        writer.write(version.cache_table, caches_to_table(caches, version.cache_table), {"split": split})
    writer.write("failures", failures_table(shard, failures), {"stage": version.cache_table})
    writer.commit(inputs, {"scenes": len(caches), "failed": len(failures)})
    return ShardResult(shard, "done", rows={version.cache_table: len(caches), "failures": len(failures)},
                       extra={"scenes": len(caches)})


def _dispatch(shard, root, splits, version_name, inputs, progress):
    return cache_log(shard, root, splits[shard][0], version_name, inputs[shard], progress)


def run(config: MetricCacheConfig) -> JobSummary:
    version = metric_version(config.version)
    dataset = Dataset(config.dataset)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    shards = sorted(s for s in logs if config.logs is None or s in config.logs)
    inputs, blocked = plan_inputs(shards, lambda s: cache_inputs(dataset, version, s, logs[s][1]))
    weights = {s: dataset.marker(INGEST.name, s).extra.get("scenes", 1) for s in shards}
    summary = run_shards(version.cache_table, _dispatch, shards, dataset.root, logs, version.name, inputs,
                         workers=config.workers, unit="scene", weights=weights, progress=config.progress, blocked=blocked,
                         complete=lambda s: dataset.is_current(version.cache_table, s, inputs[s]))
    dataset.update_manifest(version.cache_table, {"version": version.name, "label": version.label,
                                                  "failed": {r.shard: r.error for r in summary.failed}})
    return summary
