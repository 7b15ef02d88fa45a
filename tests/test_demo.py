"""The README's first command: `clear-data demo` runs every stage on the embedded synthetic world."""

from __future__ import annotations

import pyarrow.compute as pc
import pyarrow.parquet as pq

from clear_data.tables import Dataset
from pipelines.cli import main as cli


def test_demo_runs_every_stage(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli(["demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "demo finished" in printed and "PDMS (NAVSIM v1.1) of the expert" in printed
    dataset = Dataset(out / "dataset")
    labels = dataset.read("labels")
    scenes = dataset.read("scenes").num_rows
    assert labels.num_rows == scenes > 0
    per_scene = dataset.read("candidates", columns=["scene_token"])["scene_token"].value_counts()
    assert {c["counts"] for c in per_scene.to_pylist()} == {2016}
    assert dataset.read("positives").num_rows > 0 and dataset.read("pca_basis").num_rows == 1
    baselines = pq.read_table(out / "baseline_scores.parquet")  # expert (id 0) and constant velocity (id 1)
    expert = baselines.filter(pc.equal(baselines["candidate_id"], 0))
    assert baselines.num_rows == 2 * scenes and pc.mean(expert["pdms"]).as_py() > 0.8
    assert (out / "figures" / "pools_summary.png").stat().st_size > 0
    assert len(list((out / "figures").glob("bev_*.png"))) == 4
