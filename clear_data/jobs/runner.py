"""Run one task per shard — in this process, on local worker processes (loky) or on Ray — with a
progress bar counted in the work's own units (scenes), and a clean stop on SIGINT or SIGTERM.

A task is a picklable ``task(shard, *args, progress=…)`` returning a :class:`ShardResult`; it may
call ``progress(n)`` as it finishes n units (a scene), so the bar moves inside a long shard.
Named toolkit errors (``ClearDataError``) become failed results with their message; anything else
is a bug and propagates.

On SIGINT or SIGTERM the parent stops handing out work, kills its workers (loky, with psutil) or
cancels their tasks (Ray), and raises :class:`JobInterrupted` carrying what had completed. Shards
are committed atomically (``clear_data.tables``), so whatever a killed task had staged is simply
redone by the next run. Workers ignore SIGINT themselves: a terminal's Ctrl-C reaches the whole
process group, and only the parent decides.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, wait
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Mapping, Sequence

from tqdm.auto import tqdm

from clear_data.errors import ClearDataError, ConfigError, JobInterrupted
from clear_data.jobs.summary import JobSummary, ShardResult

BACKENDS = ("loky", "ray")
_POLL_S = 0.2  # how often the parent drains progress reports while tasks run


def guarded(task: Callable[..., ShardResult], shard: str, *args, progress: Callable[[int], None]) -> ShardResult:
    start = time.perf_counter()
    try:
        result = task(shard, *args, progress=progress)
    except ClearDataError as exc:
        result = ShardResult(shard, "failed", error=str(exc))
    result.seconds = time.perf_counter() - start
    return result


@contextmanager
def stop_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`JobInterrupted` in the main thread while the block runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise JobInterrupted(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Report:
    """``progress(n)`` inside a worker: units sent to the parent through a queue."""

    def __init__(self, queue, shard: str):
        self.queue, self.shard = queue, shard

    def __call__(self, n: int = 1) -> None:
        self.queue.put((self.shard, int(n)))


def run_shards(stage: str, task: Callable[..., ShardResult], shards: Sequence[str], *args, workers: int = 1,
               backend: str = "loky", unit: str = "shard", weights: Mapping[str, int] | None = None,
               complete: Callable[[str], bool] | None = None, blocked: Mapping[str, str] | None = None,
               progress: bool = True) -> JobSummary:
    """Run ``task(shard, *args, progress=…)`` for every shard not ``complete``; results in shard order.

    ``weights``: units of work per shard (its scenes), for the bar's units/s and ETA. ``blocked``:
    shard → why it cannot run (an upstream shard missing); reported failed, not run.
    """
    return _run(stage, {s: (task, s, *args) for s in shards}, workers=workers, backend=backend, unit=unit,
                weights=weights, complete=complete, blocked=blocked or {}, progress=progress)


def _run(stage: str, jobs: Mapping[str, tuple], *, workers: int, backend: str, unit: str, weights, complete,
         blocked: Mapping[str, str], progress: bool) -> JobSummary:
    """``guarded(*jobs[shard], progress=…)`` for every shard of ``jobs`` (in order) not ``complete``."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    start = time.perf_counter()
    order = list(jobs)
    results: dict[str, ShardResult] = {s: ShardResult(s, "failed", error=blocked[s]) for s in order if s in blocked}
    results.update({s: ShardResult(s, "skipped") for s in order
                    if s not in results and complete is not None and complete(s)})
    todo = [s for s in order if s not in results]
    weight = {s: int(weights.get(s, 1)) if weights else 1 for s in todo}
    bar = tqdm(total=sum(weight.values()), desc=stage, unit=unit, disable=not progress or not todo, dynamic_ncols=True)
    credited = {s: 0 for s in todo}

    def credit(shard: str, n: int) -> None:
        n = max(0, min(n, weight[shard] - credited[shard]))
        credited[shard] += n
        bar.update(n)

    def finish(result: ShardResult) -> None:
        results[result.shard] = result
        credit(result.shard, weight[result.shard])

    def summary() -> JobSummary:
        return JobSummary(stage, [results[s] for s in order if s in results], time.perf_counter() - start,
                          pending=[s for s in order if s not in results])

    try:
        with stop_signals():
            if not todo:
                pass
            elif backend == "ray":
                _run_ray({s: jobs[s] for s in todo}, workers, credit, finish)
            elif workers <= 1 or len(todo) <= 1:
                for shard in todo:
                    finish(guarded(*jobs[shard], progress=lambda n=1, s=shard: credit(s, n)))
            else:
                _run_loky({s: jobs[s] for s in todo}, workers, credit, finish)
    except JobInterrupted as exc:
        bar.close()
        raise JobInterrupted(exc.signum, summary()) from None
    bar.close()
    return summary()


def _run_loky(jobs: dict[str, tuple], workers: int, credit, finish) -> None:
    from multiprocessing.managers import SyncManager

    from joblib.externals.loky.process_executor import ProcessPoolExecutor

    manager = SyncManager()
    manager.start(_ignore_sigint)
    executor = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_ignore_sigint)
    try:
        queue = manager.Queue()
        futures = {executor.submit(guarded, *job, progress=_Report(queue, s)): s for s, job in jobs.items()}
        while futures:
            done, _ = wait(futures, timeout=_POLL_S, return_when=FIRST_COMPLETED)
            _drain(queue, credit)
            for future in done:
                futures.pop(future)
                finish(future.result())
        executor.shutdown(wait=True)
    except BaseException:
        executor.shutdown(wait=False, kill_workers=True)  # psutil: the workers and anything they started
        raise
    finally:
        manager.shutdown()


def _drain(queue, credit) -> None:
    while True:
        try:
            shard, n = queue.get_nowait()
        except Exception:  # queue.Empty (raised through the manager proxy)
            return
        credit(shard, n)


def _run_ray(jobs: dict[str, tuple], workers: int, credit, finish) -> None:
    """``guarded`` tasks on Ray. Connects to ``RAY_ADDRESS`` if set, reuses an initialised Ray, else
    starts (and afterwards stops) a local one with ``workers`` CPUs."""
    try:
        import ray
        from ray.util.queue import Queue
    except ImportError as exc:
        raise ConfigError("backend 'ray' needs the optional ray package: pip install 'clear-data[ray]'") from exc
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=max(workers, 1), include_dashboard=False)
    pending: dict[Any, str] = {}
    try:
        queue = Queue()
        remote = ray.remote(num_cpus=1)(guarded)
        puts: dict[int, Any] = {}  # an argument object shared by several shards is shipped once

        def ref(value):
            if id(value) not in puts:
                puts[id(value)] = ray.put(value)
            return puts[id(value)]

        pending = {remote.remote(job[0], job[1], *map(ref, job[2:]), progress=_Report(queue, s)): s for s, job in jobs.items()}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=_POLL_S)
            while not queue.empty():
                credit(*queue.get_nowait())
            for ref in done:
                pending.pop(ref)
                finish(ray.get(ref))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def parallel_map(fn: Callable, items: Sequence, *args, workers: int = 1, desc: str = "", unit: str = "it",
                 progress: bool = True) -> list:
    """``[fn(item, *args) for item in items]`` on local worker processes, order kept, same stop rules."""
    jobs = {str(i): (_apply, str(i), fn, item, args) for i, item in enumerate(items)}
    out = _run(desc, jobs, workers=workers, backend="loky", unit=unit, weights=None, complete=None, blocked={},
               progress=progress)
    for r in out.failed:
        raise ClearDataError(r.error)
    return [r.extra["value"] for r in out.results]


def _apply(key: str, fn: Callable, item, args: tuple, progress) -> ShardResult:
    return ShardResult(key, "done", extra={"value": fn(item, *args)})


def plan_inputs(shards: Sequence[str], inputs_of: Callable[[str], dict]) -> tuple[dict[str, dict], dict[str, str]]:
    """Each shard's inputs, or why it has none yet: ``(inputs, blocked)`` for :func:`run_shards`.

    ``inputs_of(shard)`` raises a named error (``NoDataError``) when an upstream shard is missing.
    """
    inputs, blocked = {}, {}
    for shard in shards:
        try:
            inputs[shard] = inputs_of(shard)
        except ClearDataError as exc:
            blocked[shard] = str(exc)
    return inputs, blocked
