"""Run one task per shard, in parallel, with a progress bar; failures are recorded, not fatal.

A task is a picklable callable returning a :class:`ShardResult`. Named toolkit errors
(``ClearDataError``) become failed results with their message; anything else is a bug and
propagates.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Mapping, Sequence

import pyarrow as pa
from tqdm.auto import tqdm

from clear_data.errors import ClearDataError, ConfigError

BACKENDS = ("loky", "ray")


@dataclass
class ShardResult:
    shard: str
    status: str  # "done" | "skipped" | "failed"
    rows: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


@dataclass
class JobSummary:
    stage: str
    results: list[ShardResult]
    seconds: float

    @property
    def failed(self) -> list[ShardResult]:
        return [r for r in self.results if r.status == "failed"]

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    def rows(self, table: str) -> int:
        return sum(r.rows.get(table, 0) for r in self.results)

    def render(self, tables: Sequence[str] = ()) -> str:
        lines = [
            f"{self.stage}: {len(self.results)} shards in {self.seconds:.1f} s — "
            f"{self.count('done')} written, {self.count('skipped')} already complete, {len(self.failed)} failed"
        ]
        for table in tables:
            lines.append(f"  {table}: {self.rows(table)} rows written")
        for r in self.failed:
            lines.append(f"  FAILED {r.shard}: {r.error}")
        return "\n".join(lines)


def guarded(task: Callable[..., ShardResult], shard: str, *args) -> ShardResult:
    start = time.perf_counter()
    try:
        result = task(shard, *args)
    except ClearDataError as exc:
        result = ShardResult(shard, "failed", error=str(exc))
    result.seconds = time.perf_counter() - start
    return result


def run_shards(
    stage: str,
    task: Callable[..., ShardResult],
    shards: Iterable[str],
    *args,
    workers: int = 1,
    unit: str = "shard",
    progress: bool = True,
    complete: Callable[[str], bool] | None = None,
    weights: Mapping[str, int] | None = None,
    backend: str = "loky",
) -> JobSummary:
    """Run ``task(shard, *args)`` for every shard; results come back in shard order.

    ``complete(shard)`` is checked here first, so finished shards never reach a worker.
    ``weights``: units of work per shard (e.g. scenes), so the bar shows units/s and an ETA.
    ``backend``: ``loky`` (local processes) or ``ray`` (the same tasks on a Ray cluster).
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    start = time.perf_counter()
    results: dict[str, ShardResult] = {}
    order = list(shards)
    shards = []
    for shard in order:
        if complete is not None and complete(shard):
            results[shard] = ShardResult(shard, "skipped")
        else:
            shards.append(shard)
    weight = (lambda s: int(weights.get(s, 1))) if weights else (lambda s: 1)
    bar = tqdm(total=sum(weight(s) for s in shards), desc=stage, unit=unit, disable=not progress, dynamic_ncols=True)
    if backend == "ray":
        stream = _ray_results(task, shards, args, workers) if shards else iter(())
    elif workers <= 1 or len(shards) <= 1:
        stream = (guarded(task, shard, *args) for shard in shards)
    else:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=workers, return_as="generator_unordered", backend="loky")
        stream = parallel(delayed(guarded)(task, s, *args) for s in shards)
    for result in stream:
        results[result.shard] = result
        bar.update(weight(result.shard))
    bar.close()
    return JobSummary(stage, [results[s] for s in order], time.perf_counter() - start)


def _ray_results(task: Callable[..., ShardResult], shards: Sequence[str], args: tuple, workers: int) -> Iterator[ShardResult]:
    """``guarded`` tasks on Ray, yielded as they finish. Connects to ``RAY_ADDRESS`` if set, reuses an
    initialised Ray, else starts (and afterwards stops) a local one with ``workers`` CPUs."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("backend 'ray' needs the optional ray package: pip install 'clear-data[ray]'") from exc
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=max(workers, 1), include_dashboard=False)
    try:
        remote = ray.remote(num_cpus=1)(guarded)
        shared = [ray.put(a) for a in args]  # shipped once, not once per shard
        pending = [remote.remote(task, shard, *shared) for shard in shards]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def parallel_map(fn: Callable, items: Sequence, *args, workers: int = 1, desc: str = "", unit: str = "it",
                 progress: bool = True) -> list:
    """``[fn(item, *args) for item in items]`` over joblib workers, with a progress bar; order kept."""
    bar = tqdm(total=len(items), desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)
    if workers <= 1 or len(items) <= 1:
        out = []
        for item in items:
            out.append(fn(item, *args))
            bar.update()
    else:
        from joblib import Parallel, delayed

        out = []
        for value in Parallel(n_jobs=workers, return_as="generator", backend="loky")(delayed(fn)(i, *args) for i in items):
            out.append(value)
            bar.update()
    bar.close()
    return out


@dataclass(frozen=True)
class SceneFailure:
    scene_token: str
    error: ClearDataError


def failures_table(shard: str, failures: list[SceneFailure]) -> pa.Table:
    """Rows of the ``failures`` table (without its ``stage`` partition column)."""
    return pa.table(
        {
            "shard": pa.array([shard] * len(failures), pa.string()),
            "scene_token": pa.array([f.scene_token for f in failures], pa.string()),
            "error_type": pa.array([type(f.error).__name__ for f in failures], pa.string()),
            "error": pa.array([str(f.error) for f in failures], pa.string()),
        }
    )
