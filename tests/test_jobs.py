"""Jobs a user can trust: a changed input redoes exactly what depends on it, however deep; `--add` and
new logs; files respect the umask; the manifest reads back; every table streams whole; every refused
input is one line with exit code 2 (interrupts, kills and files changed on disk: ``test_interrupts.py``)."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from clear_data.tables import Dataset
from pipelines.cli import main as cli
from tests.conftest import POOLS_GRID, committed_files, copy_dataset, stage_files, table_files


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


def test_a_changed_log_retracts_every_stage_built_from_it_however_deep(world, pipeline_dataset, tmp_path):
    """A generative log (what the vocabulary and PCA are fitted on): ingest → metric caches → positives → pools of
    that log, and the vocabulary and PCA with every log's positives and pools built from them; the other logs'
    metric caches and the split (it reads log names only) stay."""
    from clear_data.navsim.stage import log_shards
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest

    dataset = copy_dataset(pipeline_dataset, tmp_path, "deep")
    logs = sorted(log_shards(dataset))
    source = tmp_path / "logs" / "synthetic"
    shutil.copytree(world / "navsim_logs" / "synthetic", source)
    victim = source / f"{logs[0]}.pkl"  # TEST_ROLES: log 0 is the generative one
    frames = _frames(victim)
    frames[-1]["anns"]["gt_boxes"][:, 0] += 0.25
    victim.write_bytes(pickle.dumps(frames))
    before = {m.key for m in dataset.markers()}
    stages = {k.split("/")[0] for k in before}
    assert {"vocabulary", "pca", "positives", "pools_drift-pca", "metric_cache_v1", "metric_cache_v2"} <= stages
    summary = ingest(IngestConfig(source.parent, world / "maps", dataset.root, add=True, progress=False))
    assert [r.shard for r in summary.logs.done] == [logs[0]] and summary.logs.count("skipped") == 2
    kept = {m.key for m in dataset.markers()}
    expected = ({k for k in before if k.split("/")[0] in ("ingest", "ingest_maps", "split")}
                | {f"metric_cache_v{v}/{log}" for v in (1, 2) for log in logs if log != logs[0]})
    assert kept == expected, sorted(before - kept)
    assert table_files(dataset) == committed_files(dataset)  # no file of a retracted shard is left in the table folders
    assert dataset.valid_markers() == dataset.markers()


def test_new_logs_are_added_and_add_extends_the_dataset_with_a_second_folder(world, world_dataset, tmp_path, capsys):
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest

    logs = sorted((world / "navsim_logs" / "synthetic").glob("*.pkl"))
    first, second, out = tmp_path / "a" / "synthetic", tmp_path / "b" / "synthetic", tmp_path / "ds"
    first.mkdir(parents=True)
    second.mkdir(parents=True)
    shutil.copy(logs[0], first)
    assert ingest(IngestConfig(first.parent, world / "maps", out, progress=False)).logs.count("done") == 1
    shutil.copy(logs[1], first)  # a new log in the source folder: added, the first one skipped
    summary = ingest(IngestConfig(first.parent, world / "maps", out, progress=False))
    assert [r.shard for r in summary.logs.done] == [logs[1].stem] and summary.logs.count("skipped") == 1
    shutil.copy(logs[2], second)
    assert cli(["ingest", "--navsim-logs", str(second.parent), "--maps-root", str(world / "maps"), "--out", str(out)]) == 2
    assert cli(["ingest", "--navsim-logs", str(second.parent), "--maps-root", str(world / "maps"), "--out", str(out),
                "--add"]) == 0
    # rerunning the first folder (with --add) keeps the second folder's log: only logs gone from *their* source leave
    summary = ingest(IngestConfig(first.parent, world / "maps", out, add=True, progress=False))
    assert summary.logs.count("skipped") == 2 and not summary.removed
    dataset = Dataset(out)
    assert sorted(set(dataset.read("scenes", columns=["log_name"]).column("log_name").to_pylist())) == [p.stem for p in logs]
    assert stage_files(dataset, "ingest") == stage_files(world_dataset, "ingest")  # as one folder of all three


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


def test_files_of_every_later_stage_respect_the_umask(pipeline_dataset, tmp_path):
    """pca, pools, score and a trained network (checkpoint, export, log, PNGs) under umask 027: every file they
    create is 0640."""
    import pyarrow as pa

    dataset = copy_dataset(pipeline_dataset, tmp_path, "umask")
    dataset.retract("pca", "basis")
    scenes = dataset.read("scenes", columns=["scene_token", "future_poses", "log_name"]).to_pylist()
    candidates = tmp_path / "candidates.parquet"
    pq.write_table(pa.table({"scene_token": [scenes[0]["scene_token"]], "candidate_id": [0],
                             "poses": [scenes[0]["future_poses"]]}), candidates)
    (tmp_path / "grid.toml").write_text(POOLS_GRID)
    old_files = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in tmp_path.rglob("*") if p.is_file()}
    d = str(dataset.root)
    old = os.umask(0o027)
    try:
        assert cli(["pca", "--dataset", d, "--components", "4"]) == 0
        assert cli(["pools", "--dataset", d, "--config", str(tmp_path / "grid.toml"), "--scenes",
                    f"log_name = '{scenes[0]['log_name']}'"]) == 0
        assert cli(["score", "--dataset", d, "--candidates", str(candidates), "--out", str(tmp_path / "scores.parquet")]) == 0
        assert cli(["train", "vae", "--dataset", d, "--preset", "tiny", "--epochs", "1", "--batch-size", "16"]) == 0
    finally:
        os.umask(old)
    new = [p for p in tmp_path.rglob("*") if p.is_file() and old_files.get(p) != (p.stat().st_ino, p.stat().st_mtime_ns)]
    kinds = {p.suffix for p in new}
    assert {".parquet", ".json", ".safetensors", ".png"} <= kinds and any("_markers" in p.parts for p in new)
    assert {str(p.relative_to(tmp_path)): oct(p.stat().st_mode & 0o777) for p in new if p.stat().st_mode & 0o777 != 0o640} == {}


def test_the_manifest_reads_back_rows_and_hashes_of_every_committed_file(pipeline_dataset):
    from clear_data import __version__
    from clear_data.tables import load_schema, sha256_file

    manifest = json.loads((pipeline_dataset.root / "manifest.json").read_text())
    assert manifest["code_version"] == __version__
    assert {"ingest", "metric_cache_v1", "metric_cache_v2", "vocabulary_k16", "positives", "pca", "pools_drift-pca"} <= set(manifest["stages"])
    committed = pipeline_dataset.committed()
    assert sorted(manifest["tables"]) == sorted(committed)
    for table, entry in manifest["tables"].items():
        files = {str(p.relative_to(pipeline_dataset.root)): p for p in committed[table]}
        assert sorted(entry["files"]) == sorted(files) and entry["schema_version"] == load_schema(table).version
        for name, record in entry["files"].items():
            assert record == {"rows": pq.read_metadata(files[name]).num_rows, "sha256": sha256_file(files[name])}, name
        assert entry["rows"] == pipeline_dataset.read(table).num_rows, table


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
        "features frames": ["features", "--dataset", d, "--frames", "0"],
        "features checkpoint": ["features", "--dataset", d, "--encoder", "vjepa2", "--checkpoint", str(tmp_path / "none")],
        "train epochs": ["train", "vae", "--dataset", d, "--epochs", "0"],
        "train preset": ["train", "decoder", "--dataset", d, "--preset", "enormous"],
        "train config": ["train", "scorer", "--dataset", d, "--config", str(tmp_path / "none.toml")],
        "train batch": ["train", "vae", "--dataset", d, "--preset", "tiny", "--batch-size", "100000", "--name", "refused"],
    }
    for name, argv in cases.items():
        _one_line(capsys, argv)
    missing = Dataset(tmp_path / "empty")
    (missing.root).mkdir()
    for argv in (["metric-cache", "--dataset", str(missing.root)], ["vocabulary", "--dataset", str(missing.root)],
                 ["pca", "--dataset", str(missing.root)], ["positives", "--dataset", str(missing.root)],
                 ["pools", "--dataset", str(missing.root)], ["features", "--dataset", str(missing.root)],
                 ["train", "vae", "--dataset", str(missing.root), "--preset", "tiny"]):
        assert "run `clear-data" in _one_line(capsys, argv), argv  # names the stage to run first


def test_skipped_and_failed_stages_say_so(pipeline_dataset, tmp_path, capsys):
    from clear_data.navsim.stage import log_shards

    dataset = copy_dataset(pipeline_dataset, tmp_path, "again")
    assert cli(["positives", "--dataset", str(dataset.root), "--max-positives", "4"]) == 0
    out = capsys.readouterr().out
    assert "already complete" in out and "rows written" not in out and "nan" not in out
    (tmp_path / "grid.toml").write_text(POOLS_GRID)
    pools = ["pools", "--dataset", str(dataset.root), "--metric", "both", "--config", str(tmp_path / "grid.toml")]
    assert cli(pools) == 0
    out = capsys.readouterr().out
    assert "3 already complete" in out and "rows written" not in out and "nan" not in out and "k_opt over 81 scenes" in out
    # a log whose metric cache is gone: its pools (retracted with it) cannot be rebuilt; the job says which and why
    log = sorted(log_shards(dataset))[2]
    dataset.retract("metric_cache_v2", log)
    assert cli(pools) == 1
    out = capsys.readouterr().out
    assert "2 already complete, 1 failed" in out and f"FAILED {log}: " in out
    assert "metric_cache_v2 shard" in out and "run `clear-data metric-cache --version epdms` first" in out


def test_sql_runs_without_loading_the_heavy_libraries(pipeline_dataset):
    """`clear-data sql` is an interactive tool: it must not import torch, transformers or the synthetic world
    (its time is measured by pipelines/benchmarks, not here)."""
    probe = ("import sys; from pipelines.cli import main; code = main(sys.argv[1:]); "
             "heavy = sorted(m for m in ('torch', 'transformers', 'matplotlib', 'shapely', 'clear_models') if m in sys.modules); "
             "print('heavy:', heavy); sys.exit(code)")
    proc = subprocess.run([sys.executable, "-c", probe, "sql", "--dataset", str(pipeline_dataset.root), "--format", "csv",
                           "SELECT count(*) AS n FROM labels"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[-2] == str(pipeline_dataset.read("labels").num_rows) and lines[-1] == "heavy: []"


def test_help_shows_defaults_and_the_version(capsys):
    with pytest.raises(SystemExit):
        cli(["pools", "--help"])
    out = capsys.readouterr().out
    assert "(default: loky)" in out and "--metrics" in out
    with pytest.raises(SystemExit):
        cli(["--version"])
    assert capsys.readouterr().out.startswith("clear-data 0.")

