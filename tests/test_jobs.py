"""Jobs a user can trust: real signals stop a parallel job at once and a rerun finishes it byte for
byte; readers see complete shards only; a changed input redoes exactly what depends on it; files
respect the umask; every table streams whole; every refused input is one line with exit code 2."""

from __future__ import annotations

import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from clear_data.tables import Dataset
from pipelines.cli import main as cli

GRID_TOML = 'scenes_per_file = 2\n[grid]\nalphas = [0.0, 0.5, 1.0]\nsizes = [16, 64]\n'


def _copy(dataset: Dataset, parent: Path, name: str) -> Dataset:
    shutil.copytree(dataset.root, parent / name)
    return Dataset(parent / name)


def _without_pools(dataset: Dataset, parent: Path, name: str) -> Dataset:
    out = _copy(dataset, parent, name)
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
    sent = time.monotonic()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - sent < 10 and proc.returncode == 128 + signum, err[-2000:]
    assert f"interrupted by {signal.Signals(signum).name}" in err
    time.sleep(1.0)  # the resource trackers leave right after the parent
    assert not [p.pid for p in workers if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    # what a reader sees: complete shards only, and `info` names the unfinished stage
    committed = {m.shard for m in dataset.markers("pools_drift-pca")}
    assert _visible(dataset) == set(_pool_files(dataset))
    assert all(Path(f).name.startswith(tuple(committed)) for f in _visible(dataset))
    scenes = sum(m.extra["scenes"] for m in dataset.markers("pools_drift-pca"))
    if committed:
        assert cli(["sql", "--dataset", str(dataset.root), "--format", "csv", "SELECT count(*) FROM labels"]) == 0
    assert "pools_drift-pca" in dataset.incomplete() and scenes < 81
    # a rerun finishes the job with the bytes of an uninterrupted run
    assert cli(["pools", "--dataset", str(dataset.root), "--config", str(parent / "grid.toml")]) == 0
    assert _pool_files(dataset) == expected and not dataset.incomplete()


def _frames(path: Path):
    with open(path, "rb") as f:
        return pickle.load(f)


def test_a_changed_log_redoes_exactly_what_depends_on_it(world, tmp_path, capsys):
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest
    from pipelines.metric_cache import MetricCacheConfig
    from pipelines.metric_cache import run as metric_cache

    logs = tmp_path / "navsim_logs" / "synthetic"
    shutil.copytree(world / "navsim_logs" / "synthetic", logs)
    out = tmp_path / "ds"
    ingest(IngestConfig(logs.parent, world / "maps", out, progress=False))
    metric_cache(MetricCacheConfig(out, progress=False))
    dataset = Dataset(out)
    before = {m.key: m.digest for m in dataset.markers()}
    victim = sorted(logs.glob("*.pkl"))[0]
    frames = _frames(victim)
    frames[-1]["anns"]["gt_boxes"][:, 0] += 0.25  # the same name, different content
    victim.write_bytes(pickle.dumps(frames))
    summary = ingest(IngestConfig(logs.parent, world / "maps", out, progress=False))
    assert summary.logs.count("done") == 1 and summary.logs.count("skipped") == 2
    assert dataset.marker("metric_cache_v1", victim.stem) is None  # built from the old log: retracted
    cache = metric_cache(MetricCacheConfig(out, progress=False))
    assert [r.shard for r in cache.results if r.status == "done"] == [victim.stem] and cache.count("skipped") == 2
    after = {m.key: m.digest for m in dataset.markers()}
    changed = sorted(k for k in after if after[k] != before.get(k))
    assert changed == [f"ingest/{victim.stem}", f"metric_cache_v1/{victim.stem}"]
    # a log that leaves the source leaves the dataset, with what was built from it
    victim.unlink()
    summary = ingest(IngestConfig(logs.parent, world / "maps", out, progress=False))
    assert summary.removed == [f"ingest/{victim.stem}", f"metric_cache_v1/{victim.stem}"]
    assert victim.stem not in set(dataset.read("scenes", columns=["log_name"]).column("log_name").to_pylist())
    # another source folder would mix two inputs: refused unless asked for
    other = tmp_path / "other" / "synthetic"
    shutil.copytree(world / "navsim_logs" / "synthetic", other)
    capsys.readouterr()
    assert cli(["ingest", "--navsim-logs", str(other.parent), "--maps-root", str(world / "maps"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "would mix two sources" in err and "--add" in err and len(err.strip().splitlines()) == 1


def test_a_new_world_in_the_same_folder_replaces_the_old_one(tmp_path):
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest
    from pipelines.metric_cache import MetricCacheConfig
    from pipelines.metric_cache import run as metric_cache
    from pipelines.synth import SynthConfig
    from pipelines.synth import run as synth

    world, out = tmp_path / "world", tmp_path / "ds"
    synth(SynthConfig(out=world, logs=1, seed=0, frames=16, images=False))
    ingest(IngestConfig(world / "navsim_logs", world / "maps", out, progress=False))
    metric_cache(MetricCacheConfig(out, progress=False))
    first = set(Dataset(out).read("scenes", columns=["log_name"]).column("log_name").to_pylist())
    synth(SynthConfig(out=world, logs=1, seed=1, frames=16, images=False))  # the demo with --seed 1 after --seed 0
    summary = ingest(IngestConfig(world / "navsim_logs", world / "maps", out, progress=False))
    assert summary.maps.count("done") >= 1  # the maps changed too: redone
    second = set(Dataset(out).read("scenes", columns=["log_name"]).column("log_name").to_pylist())
    assert second and not first & second  # one world, never a mix
    assert not Dataset(out).markers("metric_cache_v1")  # built from the old world: retracted
    assert metric_cache(MetricCacheConfig(out, progress=False)).count("done") == 1


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o002, 0o664)])
def test_files_respect_the_umask(world, tmp_path, umask, mode):
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest

    old = os.umask(umask)
    try:
        out = tmp_path / "ds"
        ingest(IngestConfig(world / "navsim_logs", world / "maps", out, progress=False))
    finally:
        os.umask(old)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert any(p.suffix == ".parquet" for p in files) and any(p.name == "manifest.json" for p in files)
    assert {oct(p.stat().st_mode & 0o777) for p in files} == {oct(mode)}


def test_every_table_streams_whole(pipeline_dataset):
    from torch.utils.data import DataLoader

    from clear_models.data import VALID_SUFFIX, ParquetStream, collate

    tables = pipeline_dataset.present_tables()
    assert {"candidates", "labels", "schemes", "scenes", "metric_cache_v2", "failures"} <= set(tables)
    for table in tables:
        stream = ParquetStream.from_table(pipeline_dataset, table, shuffle=False, batch_rows=64)
        rows = 0
        for batch in DataLoader(stream, batch_size=16, collate_fn=collate):
            values = [v for key, column in batch.items() if isinstance(column, list) for v in column]
            assert all(v is not None for v in values), table
            rows += len(batch["_position"])
        assert rows == pipeline_dataset.read(table).num_rows, table
    row = next(iter(ParquetStream.from_table(pipeline_dataset, "candidates", shuffle=False)))
    assert row["pdms_collision_token" + VALID_SUFFIX] in (True, False) and isinstance(row["pdms_collision_token"], str)


# -- one line, the documented exit code --------------------------------------------------------
def _one_line(capsys, argv, code: int = 2) -> str:
    assert cli(argv) == code, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"clear-data {argv[0]}: error: "), err
    return err


def test_refused_input_is_one_line_with_exit_code_2(pipeline_dataset, world, tmp_path, capsys):
    d = str(pipeline_dataset.root)
    assert "Parser Error" in _one_line(capsys, ["sql", "--dataset", d, "SELEC count(*) FROM scenes"])
    assert "no_such_table" in _one_line(capsys, ["sql", "--dataset", d, "SELECT * FROM no_such_table"])
    assert "no such dataset" in _one_line(capsys, ["sql", "--dataset", str(tmp_path / "nope"), "SELECT 1"])
    assert "no such dataset" in _one_line(capsys, ["info", "--dataset", str(tmp_path / "nope")])
    bad = tmp_path / "bad.parquet"
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"scene_token": ["a"], "candidate_id": [0]}), bad)
    assert "missing columns ['poses']" in _one_line(capsys, ["score", "--dataset", d, "--candidates", str(bad),
                                                             "--out", str(tmp_path / "o.parquet")])
    assert not (tmp_path / "o.parquet").exists()
    # each subcommand's own validation, through the CLI
    maps, logs = str(world / "maps"), str(world / "navsim_logs")
    cases = {
        "synth": ["synth", "--out", str(tmp_path / "w"), "--logs", "-1"],
        "ingest": ["ingest", "--navsim-logs", str(tmp_path / "nope"), "--maps-root", maps, "--out", str(tmp_path / "x")],
        "ingest workers": ["ingest", "--navsim-logs", logs, "--maps-root", maps, "--out", str(tmp_path / "x"), "--workers", "0"],
        "ingest interval": ["ingest", "--navsim-logs", logs, "--maps-root", maps, "--out", str(tmp_path / "x"),
                            "--frame-interval", "0"],
        "ingest tokens": ["ingest", "--navsim-logs", logs, "--maps-root", maps, "--out", str(tmp_path / "x"),
                          "--tokens", str(tmp_path / "none.txt")],
        "metric-cache": ["metric-cache", "--dataset", d, "--version", "navsim_v3"],
        "score": ["score", "--dataset", d, "--candidates", str(bad), "--out", str(tmp_path / "o.parquet"), "--metric", "bogus"],
        "score ec": ["score", "--dataset", d, "--candidates", str(bad), "--out", str(tmp_path / "o.parquet"),
                     "--ec-pairs", "same-id"],
        "vocabulary": ["vocabulary", "--dataset", d, "--size", "0"],
        "positives": ["positives", "--dataset", d, "--metric", "bogus"],
        "positives size": ["positives", "--dataset", d, "--vocabulary-size", "999"],
        "pca": ["pca", "--dataset", d, "--variance-target", "2"],
        "pools metric": ["pools", "--dataset", d, "--metric", "bogus"],
        "pools scenes": ["pools", "--dataset", d, "--scenes", "no_such_column = 1"],
        "pools config": ["pools", "--dataset", d, "--config", str(tmp_path / "none.toml")],
        "pools generator": ["pools", "--dataset", d, "--generator", "nope"],
    }
    for name, argv in cases.items():
        _one_line(capsys, argv)
    missing = Dataset(tmp_path / "empty")
    (missing.root).mkdir()
    for argv in (["metric-cache", "--dataset", str(missing.root)], ["vocabulary", "--dataset", str(missing.root)],
                 ["pca", "--dataset", str(missing.root)], ["positives", "--dataset", str(missing.root)],
                 ["pools", "--dataset", str(missing.root)]):
        assert "run `clear-data" in _one_line(capsys, argv), argv  # names the stage to run first


def test_skipped_and_failed_stages_say_so(pipeline_dataset, tmp_path, capsys):
    dataset = _copy(pipeline_dataset, tmp_path, "again")
    assert cli(["positives", "--dataset", str(dataset.root), "--max-positives", "4"]) == 0
    out = capsys.readouterr().out
    assert "already complete" in out and "rows written" not in out and "nan" not in out
    (tmp_path / "grid.toml").write_text("[grid]\nalphas = [0.0, 1.0]\nsizes = [4]\n")  # the fixture's pools
    assert cli(["pools", "--dataset", str(dataset.root), "--metric", "both", "--config", str(tmp_path / "grid.toml")]) == 0
    out = capsys.readouterr().out
    assert "3 already complete" in out and "rows written" not in out and "nan" not in out and "k_opt over 81 scenes" in out


def test_sql_answers_well_under_a_second_of_overhead(pipeline_dataset):
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pipelines.cli", "sql", "--dataset", str(pipeline_dataset.root),
                           "--format", "csv", "SELECT count(*) AS n FROM labels"], capture_output=True, text=True)
    seconds = time.perf_counter() - start
    assert proc.returncode == 0 and proc.stdout.strip().splitlines()[-1] == str(pipeline_dataset.read("labels").num_rows)
    assert seconds < 2.5, seconds  # ~0.8 s on an idle 2-core machine; generous for a loaded CI box


def test_help_shows_defaults_and_the_version(capsys):
    with pytest.raises(SystemExit):
        cli(["pools", "--help"])
    out = capsys.readouterr().out
    assert "(default: loky)" in out and "--metrics" in out
    with pytest.raises(SystemExit):
        cli(["--version"])
    assert capsys.readouterr().out.startswith("clear-data 0.")

