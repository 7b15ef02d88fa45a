"""The pools stage on one log: every selected scene's pool, scored and labelled, written in parts.

A log's scenes are pooled ``scenes_per_file`` at a time, which bounds a worker's memory (about
1 MB per scene); each chunk becomes one part file of each table (``<log>__part00000``), staged
until the whole log is done, then committed with its marker. A scene that cannot be pooled (no
metric cache row, no inputs for the generator, a named error while generating or scoring)
becomes a ``failures`` row (stage ``pools``) and the log goes on.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass
from typing import Any

from clear_data.errors import ClearDataError, SceneError
from clear_data.jobs import SceneFailure, ShardResult, Stage, failures_table
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.versions import MetricVersion
from clear_data.pools.generator import Generator, GeneratorSpec, generator_checkpoint
from clear_data.pools.labels import KOptRule
from clear_data.pools.pool import build_pool
from clear_data.pools.schemes import SchemeGrid
from clear_data.pools.tables import candidates_table, labels_table, schemes_table
from clear_data.tables import Dataset
from clear_data.trajectory.experts import read_log_experts

TABLES = ("candidates", "schemes", "labels")


def pools_stage(generator: str) -> Stage:
    """Pools of each generator are their own stage and ``generator=`` partition: they coexist and compare."""
    return Stage(f"pools_{generator}", TABLES + ("failures",), f"clear-data pools --generator {generator}")


def part_name(log: str, part: int) -> str:
    return f"{log}__part{part:05d}"


@dataclass(frozen=True)
class PoolPlan:
    """What every log task needs; picklable (loky, Ray)."""

    spec: GeneratorSpec
    generator: Generator
    grid: SchemeGrid
    seed: int
    metrics: tuple[MetricVersion, ...]  # computed, pdms first
    label_metric: str
    rule: KOptRule
    human_filter: bool
    scenes_per_file: int

    @property
    def computed(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.metrics)


def _read_caches(dataset: Dataset, metric: MetricVersion, split: str, log: str):
    """The log's metric-cache table (arrow) and token → row ({} when every scene of the log failed caching)."""
    path = dataset.shard_path(metric.cache_table, log, {"split": split})
    if not path.is_file():
        return None, {}
    table = dataset.read_shard(metric.cache_table, log, {"split": split})
    return table, {t: i for i, t in enumerate(table.column("scene_token").to_pylist())}


def pool_log(shard: str, dataset: Dataset, split: str, tokens: tuple[str, ...], plan: PoolPlan, inputs: dict,
             progress) -> ShardResult:
    """Pools of one log's selected scenes, committed part by part with the log's marker."""
    cpu_start = time.process_time()
    scenes = plan.spec.read_scenes(dataset, split, shard, plan.generator)
    experts = read_log_experts(dataset, split, shard)
    caches = {m.name: _read_caches(dataset, m, split, shard) for m in plan.metrics}
    stage = pools_stage(plan.spec.name)
    checkpoint = generator_checkpoint(plan.generator)
    writer = dataset.begin(stage.name, shard)
    failures, pooled = [], 0
    for part, start in enumerate(range(0, len(tokens), plan.scenes_per_file)):
        chunk = tokens[start:start + plan.scenes_per_file]
        records = {}
        for m in plan.metrics:
            table, index = caches[m.name]
            rows = [index[t] for t in chunk if t in index]
            records[m.name] = {c.scene_token: c for c in caches_from_table(table.take(rows))} if rows else {}
        pools = []
        for token in chunk:
            try:
                pools.append(_pool_scene(token, scenes, experts, records, plan))
            except ClearDataError as exc:
                failures.append(SceneFailure(token, exc))
            progress(1)
        if pools:
            name, part_of = part_name(shard, part), {"generator": plan.spec.name, "split": split}
            writer.write("candidates", candidates_table(pools, shard, plan.grid, checkpoint, plan.computed), part_of, name)
            writer.write("schemes", schemes_table(pools, shard, plan.grid, plan.computed), part_of, name)
            writer.write("labels", labels_table(pools, shard, plan.grid, plan.computed, plan.label_metric, plan.rule), part_of, name)
            pooled += len(pools)
    writer.write("failures", failures_table(shard, failures), {"stage": stage.name})
    writer.commit(inputs, {"scenes": pooled, "failed": len(failures)})
    rows = {"candidates": pooled * plan.grid.total_candidates, "schemes": pooled * plan.grid.num_schemes, "labels": pooled,
            "failures": len(failures)}
    return ShardResult(shard, "done", rows=rows, extra={"scenes": pooled, "failed": len(failures),
                                                        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                                                        "cpu_s": time.process_time() - cpu_start})


def _pool_scene(token: str, scenes: dict[str, Any], experts: dict, records: dict, plan: PoolPlan):
    caches = {}
    for m in plan.metrics:
        if token not in records[m.name]:
            raise SceneError(token, f"no {m.cache_table} row (see failures, stage {m.cache_table})")
        caches[m.name] = records[m.name][token]
    if token not in scenes:
        raise SceneError(token, f"no inputs for generator {plan.spec.name!r} (see the failures of its upstream stages)")
    return build_pool(token, scenes[token], experts[token][0], plan.generator, plan.grid, plan.seed, plan.metrics, caches,
                      plan.rule, plan.human_filter)
