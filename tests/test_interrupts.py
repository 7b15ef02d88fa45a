"""Interrupts and changes on disk, as a user meets them: a real SIGINT / SIGTERM stops every stage (in process,
on loky workers, on Ray) and a rerun skips what was committed, clears what was staged and ends with the
bytes of an uninterrupted run; a SIGKILL at a fixed point leaves nothing partial in the table folders; a
committed file changed on disk, even at its size, is found by hash by the job that reads it."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import ray

from clear_data.tables import Dataset
from pipelines.cli import main as cli
from tests.conftest import (
    POOLS_GRID,
    POOLS_TABLES,
    committed_files,
    copy_dataset,
    pools_config,
    pools_files,
    pools_globbed,
    scenes_in,
    small_grid,
    stage_files,
    table_files,
)

GRID_TOML = 'scenes_per_file = 2\n[grid]\nalphas = [0.0, 0.5, 1.0]\nsizes = [16, 64]\n'


def _without_pools(dataset: Dataset, parent: Path, name: str) -> Dataset:
    out = copy_dataset(dataset, parent, name)
    for m in out.markers("pools_drift-pca"):
        out.retract("pools_drift-pca", m.shard)
    return out


def _pool_files(dataset: Dataset) -> dict[str, bytes]:
    tables = ("candidates", "schemes", "labels")
    return {str(p.relative_to(dataset.root)): p.read_bytes() for t in tables for p in dataset.files(t)}


def _visible(dataset: Dataset) -> set[str]:
    """Every parquet file a glob on the documented paths finds (what pl.scan_parquet would read)."""
    return {str(p.relative_to(dataset.root)) for t in ("candidates", "schemes", "labels")
            for p in (dataset.root / t).rglob("*.parquet")}


def _identity(dataset: Dataset, stage: str, shard: str) -> dict[str, tuple[int, int]]:
    """(inode, mtime) of a shard's marker and files: unchanged when a rerun skips the shard."""
    marker = dataset.marker(stage, shard)
    paths = [dataset.root / "_markers" / stage / f"{shard}.json"] + [dataset.root / f.path for f in marker.files]
    return {str(p): (p.stat().st_ino, p.stat().st_mtime_ns) for p in paths}


@pytest.fixture(scope="module")
def reference(pipeline_dataset, tmp_path_factory):
    """Pools of the pipeline dataset on the test grid, uninterrupted."""
    parent = tmp_path_factory.mktemp("jobs")
    (parent / "grid.toml").write_text(GRID_TOML)
    dataset = _without_pools(pipeline_dataset, parent, "reference")
    assert cli(["pools", "--dataset", str(dataset.root), "--config", str(parent / "grid.toml")]) == 0
    return parent, _pool_files(dataset)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_parallel_job_and_a_rerun_completes_it(pipeline_dataset, reference, tmp_path, signum):
    from pipelines.pools import PoolsConfig
    from pipelines.pools import run as pools

    parent, expected = reference
    dataset = _without_pools(pipeline_dataset, tmp_path, "interrupted")
    command = [sys.executable, "-m", "pipelines.cli", "pools", "--dataset", str(dataset.root), "--workers", "2",
               "--config", str(parent / "grid.toml")]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    staging = dataset.root / "_staging" / "pools_drift-pca"
    deadline = time.monotonic() + 120
    while not list(staging.rglob("*.parquet")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert proc.poll() is None and workers, "the job ended before it could be interrupted"
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err[-2000:]
    assert f"interrupted by {signal.Signals(signum).name}" in err
    gone, alive = psutil.wait_procs(workers, timeout=30)  # the resource trackers leave right after the parent
    assert not [p.pid for p in alive]
    # what a reader sees: complete shards only, and `info` names the unfinished stage
    committed = {m.shard for m in dataset.markers("pools_drift-pca")}
    assert _visible(dataset) == set(_pool_files(dataset))
    assert all(Path(f).name.startswith(tuple(committed)) for f in _visible(dataset))
    scenes = sum(m.extra["scenes"] for m in dataset.markers("pools_drift-pca"))
    if committed:
        assert cli(["sql", "--dataset", str(dataset.root), "--format", "csv", "SELECT count(*) FROM labels"]) == 0
    assert "pools_drift-pca" in dataset.incomplete() and scenes < 81
    staged = {p.name for p in staging.iterdir()}  # what the workers were writing: left for the next run, never read
    assert staged and not staged & committed
    kept = {shard: _identity(dataset, "pools_drift-pca", shard) for shard in committed}
    # a rerun skips the committed shards, clears the staged ones and ends with the bytes of an uninterrupted run
    summary = pools(PoolsConfig.from_toml(dataset.root, parent / "grid.toml", progress=False))
    assert summary.exit_code == 0 and summary.jobs.count("skipped") == len(committed)
    assert {shard: _identity(dataset, "pools_drift-pca", shard) for shard in committed} == kept
    assert _pool_files(dataset) == expected and not dataset.incomplete() and not list(staging.iterdir())


# -- an interrupt at a fixed point of every stage, in process ---------------------------------------
def _signal_at_the_second_shard(monkeypatch, signum: int) -> dict:
    """A real ``signum`` to this process right after the job stages the first file of its second shard
    (its first one committed). Refused (not sent) when the job has not installed a handler for it."""
    from clear_data.tables.dataset import ShardWriter

    write, commit = ShardWriter.write, ShardWriter.commit
    seen = {"committed": [], "staged": None}

    def committing(self, *args, **kwargs):
        marker = commit(self, *args, **kwargs)
        seen["committed"].append(self.shard)
        return marker

    def writing(self, *args, **kwargs):
        record = write(self, *args, **kwargs)
        if seen["committed"] and seen["staged"] is None:
            seen["staged"] = (self.stage, self.shard)
            handler = signal.getsignal(signum)
            assert handler not in (signal.SIG_DFL, signal.SIG_IGN, signal.default_int_handler), "no handler: would kill pytest"
            signal.raise_signal(signum)
        return record

    monkeypatch.setattr(ShardWriter, "write", writing)
    monkeypatch.setattr(ShardWriter, "commit", committing)
    return seen


STAGES = {  # stage → (its command's arguments after --dataset, the stage whose shards are redone)
    "metric-cache": (["metric-cache"], "metric_cache_v1", signal.SIGINT),
    "positives": (["positives", "--max-positives", "4"], "positives", signal.SIGTERM),
    "pools": (["pools", "--metric", "both"], "pools_drift-pca", signal.SIGINT),
}


@pytest.mark.parametrize("name", ["ingest", *STAGES])
def test_every_stage_stops_on_a_signal_and_a_rerun_continues_where_it_stopped(name, world, world_dataset, pipeline_dataset,
                                                                             tmp_path, monkeypatch, capsys):
    """Ingest from nothing; each later stage with its first log kept and the other two to redo. The reference
    bytes are the session fixtures' (the same stages, uninterrupted)."""
    root = tmp_path / "ds"
    if name == "ingest":
        reference, stage, signum, kept = world_dataset, "ingest", signal.SIGTERM, 0
        argv = ["ingest", "--navsim-logs", str(world / "navsim_logs"), "--maps-root", str(world / "maps"), "--out", str(root)]
    else:
        (args, stage, signum), reference, kept = STAGES[name], pipeline_dataset, 1
        shutil.copytree(pipeline_dataset.root, root)
        for m in Dataset(root).markers(stage)[kept:]:
            Dataset(root).retract(stage, m.shard)
        (tmp_path / "grid.toml").write_text(POOLS_GRID)
        argv = [args[0], "--dataset", str(root), *args[1:]] + (["--config", str(tmp_path / "grid.toml")] if name == "pools" else [])
    dataset, shards = Dataset(root), len(reference.markers(stage))
    with monkeypatch.context() as patch:
        seen = _signal_at_the_second_shard(patch, signum)
        capsys.readouterr()
        assert cli(argv) == 128 + signum
    err = capsys.readouterr().err
    assert f"interrupted by {signal.Signals(signum).name}" in err and f"1 written, {kept} already complete" in err, err
    (committed,), (staged_stage, staged) = seen["committed"], seen["staged"]
    assert staged_stage == stage and len(dataset.markers(stage)) == kept + 1 and dataset.marker(stage, committed)
    # the shard it was writing stays in _staging (never read; `info` lists it); a reader sees committed files only
    assert list((root / "_staging" / stage / staged).rglob("*.parquet")) and dataset.marker(stage, staged) is None
    assert table_files(dataset) == committed_files(dataset)
    assert staged in dataset.incomplete()[stage]
    before = _identity(dataset, stage, committed)
    # the rerun skips what was committed, redoes the rest and clears _staging: the bytes of an uninterrupted run
    assert cli(argv) == 0
    assert f"{shards - kept - 1} written, {kept + 1} already complete" in capsys.readouterr().out
    assert _identity(dataset, stage, committed) == before
    assert stage_files(dataset, stage) == stage_files(reference, stage)
    assert not list((root / "_staging").rglob("*.parquet")) and not dataset.incomplete()


def test_the_metric_cache_is_rebuilt_byte_for_byte(pipeline_dataset, tmp_path):
    from clear_data.navsim.stage import log_shards
    from pipelines.metric_cache import MetricCacheConfig
    from pipelines.metric_cache import run as metric_cache

    dataset = copy_dataset(pipeline_dataset, tmp_path, "cache")
    log = sorted(log_shards(dataset))[1]
    for version, stage in (("pdms", "metric_cache_v1"), ("epdms", "metric_cache_v2")):
        dataset.retract(stage, log)
        assert not [f for f in stage_files(dataset, stage) if log in f]
        summary = metric_cache(MetricCacheConfig(dataset.root, version, progress=False))
        assert [r.shard for r in summary.done] == [log] and summary.count("skipped") == 2
        assert stage_files(dataset, stage) == stage_files(pipeline_dataset, stage)


# -- integrity: a committed file changed on disk ------------------------------------------------------
def test_a_same_size_change_is_found_by_hash_where_the_bytes_matter(world, pipeline_dataset, tmp_path, capsys):
    from clear_data.navsim.stage import log_shards
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest
    from pipelines.metric_cache import MetricCacheConfig
    from pipelines.metric_cache import run as metric_cache

    dataset = copy_dataset(pipeline_dataset, tmp_path, "flipped")
    log = sorted(log_shards(dataset))[0]
    agents = next(f for f in dataset.marker("ingest", log).files if f.table == "agents")
    path = dataset.root / agents.path
    original = path.read_bytes()
    flipped = bytearray(original)
    flipped[len(flipped) // 2] ^= 0xFF  # one byte, the size unchanged
    path.write_bytes(bytes(flipped))
    before = {m.key: m.digest for m in dataset.markers()}
    # `info --verify` names the shard and the file, exit code 1; without --verify only sizes are checked
    assert cli(["info", "--dataset", str(dataset.root), "--brief", "--verify"]) == 1
    out = capsys.readouterr().out
    assert f"ingest/{log}: {agents.path}: sha256 differs" in out and "1 of" in out
    # the job that reads it refuses that log, naming the stage to rerun; the other logs are current
    summary = metric_cache(MetricCacheConfig(dataset.root, progress=False))
    assert [r.shard for r in summary.failed] == [log] and summary.count("skipped") == 2
    assert "changed on disk" in summary.failed[0].error and "`clear-data ingest`" in summary.failed[0].error
    # an ingest rerun redoes exactly that log; its bytes come back, so nothing built from it is retracted
    summary = ingest(IngestConfig(world / "navsim_logs", world / "maps", dataset.root, progress=False))
    assert [r.shard for r in summary.logs.done] == [log] and summary.logs.count("skipped") == 2
    assert path.read_bytes() == original and {m.key: m.digest for m in dataset.markers()} == before
    assert cli(["info", "--dataset", str(dataset.root), "--brief", "--verify"]) == 0
    assert "verified: " in capsys.readouterr().out


# -- the pool job: a SIGKILL at a fixed point, the Ray backend -----------------------------------------
_CHILD = """
import json, os, signal, sys
from clear_data.pools.schemes import SchemeGrid
from clear_data.tables import dataset as tables
from pipelines.pools import PoolsConfig, run
a = json.loads(sys.argv[1])
write, write_json = tables.ShardWriter.write, tables.write_json

def staged(self, table, data, partition=None, name=None):  # SIGKILL once the first part file is staged
    record = write(self, table, data, partition, name)
    if a["at"] == "staged" and table == "labels":
        os.kill(os.getpid(), signal.SIGKILL)
    return record

def marker(path, value):  # SIGKILL after the second log's files are moved into place, before its marker
    if a["at"] == "moved" and "_markers" in str(path) and value["shard"] == a["second"]:
        os.kill(os.getpid(), signal.SIGKILL)
    write_json(path, value)

tables.ShardWriter.write, tables.write_json = staged, marker
run(PoolsConfig.from_toml(a["root"], scenes=a["scenes"], progress=False, scenes_per_file=2,
                          grid=SchemeGrid(tuple(a["alphas"]), tuple(a["sizes"]))))
"""


@pytest.mark.parametrize("at", ["staged", "moved"])
def test_killed_job_shows_nothing_partial_and_resumes_to_identical_bytes(pools_small, pools_base, tmp_path, at):
    """SIGKILL (no cleanup at all) at a fixed point: once the first part file is staged, or between moving the
    second log's files into place and writing its marker. A glob of the table folders sees no partial shard (only a
    complete, unmarked one in the second case, which the dataset's readers ignore); a rerun completes the job."""
    import signal

    from clear_data.pools import pools_stage
    from pipelines.pools import run

    POOLS = pools_stage("drift-pca")

    dataset, cached, spare, _ = pools_small
    first, second = sorted(m.shard for m in dataset.markers(POOLS.name))
    killed = copy_dataset(pools_base[0], tmp_path, "killed")
    args = json.dumps({"root": str(killed.root), "scenes": scenes_in(cached + (spare,)), "alphas": small_grid().alphas, "sizes": small_grid().sizes,
                       "at": at, "second": second})
    proc = subprocess.run([sys.executable, "-c", _CHILD, args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    staging = killed.root / "_staging" / POOLS.name
    if at == "staged":
        assert not killed.markers(POOLS.name) and not pools_globbed(killed) and not killed.has_table("labels")
        assert [p.name for p in staging.iterdir()] == [first]
    else:
        assert [m.shard for m in killed.markers(POOLS.name)] == [first]
        assert set(pools_globbed(killed)) - set(pools_files(killed)) == {p for p in pools_files(dataset) if second in p}  # whole
        assert {str(p.relative_to(killed.root)) for t in POOLS_TABLES for p in killed.files(t)} == {
            p for p in pools_files(killed) if "failures" not in p}
    assert killed.incomplete().get(POOLS.name) == [first if at == "staged" else second]  # `info` lists the shard
    summary = run(pools_config(killed.root, cached + (spare,)))
    assert summary.jobs.count("done") == (2 if at == "staged" else 1) and not list(staging.rglob("*.parquet"))
    assert pools_globbed(killed) == pools_files(killed) == pools_files(dataset)


@pytest.fixture(scope="module")
def ray_session():
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_ray_backend_gives_identical_bytes(pools_small, pools_base, tmp_path, ray_session):
    from pipelines.pools import run

    dataset, cached, spare, _ = pools_small
    other = copy_dataset(pools_base[0], tmp_path, "ray")
    summary = run(pools_config(other.root, cached + (spare,), backend="ray", workers=2))
    assert summary.jobs.count("done") == 2
    assert pools_files(other) == pools_files(dataset) == pools_globbed(other)


def test_a_signal_stops_the_ray_backend_and_a_rerun_continues(pools_small, pools_base, tmp_path, ray_session, monkeypatch):
    """SIGINT to the driver as Ray reports the first finished log: the rest is cancelled, the finished log kept
    and skipped by the rerun."""
    import signal

    from clear_data.errors import JobInterrupted
    from pipelines.pools import run

    dataset, cached, spare, _ = pools_small
    other = copy_dataset(pools_base[0], tmp_path, "ray_stopped")
    wait = ray.wait

    def reported(refs, **kwargs):
        done, rest = wait(refs, **kwargs)
        if done:
            signal.raise_signal(signal.SIGINT)
        return done, rest

    monkeypatch.setattr(ray, "wait", reported)
    with pytest.raises(JobInterrupted) as stopped:
        run(pools_config(other.root, cached + (spare,), backend="ray", workers=2))
    monkeypatch.undo()
    assert stopped.value.exit_code == 130 and stopped.value.summary.pending
    committed = [m.shard for m in other.markers("pools_drift-pca")]
    assert 1 <= len(committed) < 2 and set(pools_globbed(other)) == set(pools_files(other))
    summary = run(pools_config(other.root, cached + (spare,)))
    assert summary.jobs.count("skipped") == len(committed) and summary.jobs.count("done") == 2 - len(committed)
    assert pools_files(other) == pools_files(dataset) == pools_globbed(other)
