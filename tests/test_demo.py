"""The README's first command: `clear-data demo` runs every stage, data and models, on the embedded world
(here with --quick: one epoch per network, so the test checks the plumbing, not what is learned)."""

from __future__ import annotations

import json

from clear_data.tables import Dataset
from pipelines.cli import main as cli


def test_demo_runs_every_stage(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli(["demo", "--out", str(out), "--logs", "10", "--quick"]) == 0
    printed = capsys.readouterr().out
    assert "demo finished" in printed and "report (Markdown + PNG)" in printed
    dataset = Dataset(out / "dataset")
    scenes = dataset.read("scenes").num_rows
    labels = dataset.read("labels")
    pooled = dataset.read("scenes", columns=["log_name"]).column("log_name").to_pylist()
    roles = {r["log_name"]: r["role"] for r in dataset.read("splits").to_pylist()}
    pooled = sum(roles[log] in ("contrastive", "validation", "test") for log in pooled)
    # pools only where the decoder never trained: contrastive (scorer, scheduler), validation and test logs
    assert labels.num_rows == pooled > 0 and set(labels.column("generator").to_pylist()) == {"clear-decoder"}
    per_scene = dataset.read("candidates", columns=["scene_token"])["scene_token"].value_counts()
    assert {c["counts"] for c in per_scene.to_pylist()} == {96}  # --quick: 6 α × N = 16
    for table in ("positives", "pca_basis", "features", "qa", "llm_features"):
        assert dataset.read(table).num_rows > 0, table
    for model in ("vae", "decoder", "llm", "scheduler", "scorer"):
        assert (out / "dataset" / "models" / model / "default" / "metrics.json").is_file(), model
    assert (out / "dataset" / "models" / "scorer" / "visual" / "metrics.json").is_file()
    assert (out / "submission.parquet").is_file() and (out / "evaluation" / "pdms.csv").is_file()
    report = json.loads((out / "dataset" / "report" / "report.json").read_text())
    splits = dataset.read("splits").to_pylist()
    assert sorted(r["log_name"] for r in splits) == sorted(set(dataset.read("scenes").column("log_name").to_pylist()))
    assert len({r["log_name"] for r in splits}) == len(splits) == 10  # one role a log
    test = [r["log_name"] for r in splits if r["role"] == "test"]
    assert report["test_logs"] == test and 0 < report["scenes"] < scenes
    assert all(r["scenes"] == report["scenes"] and len(r["ci95"]) == 2 for r in report["rows"]), report["rows"]
    for model in ("vae", "decoder", "llm", "scheduler", "scorer"):
        record = json.loads((out / "dataset" / "models" / model / "default" / "run.json").read_text())
        assert record["data"]["logs"] and not set(record["data"]["logs"]) & set(test), model
    assert (out / "dataset" / "report" / "ablation.png").stat().st_size > 0
    assert (out / "figures" / "pools_summary.png").stat().st_size > 0
    assert len(list((out / "figures").glob("bev_*.png"))) == 4
