"""End to end against the official NAVSIM v1.1 scores: our ingest → metric cache → simulator → scorer.

The scorer's own tests feed it the official simulated states; this one owns every step, through
the `clear-data score` command, and requires every candidate to match every sub-score.
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq

from pipelines.cli import main as cli
from tests.conftest import assert_same_scores

SUB_SCORES = ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms")


def test_score_cli_reproduces_official_v1(set_a, tmp_path, capsys):
    out = tmp_path / "scores.parquet"
    code = cli(["score", "--navsim-logs", str(set_a / "navsim_logs"), "--maps-root", str(set_a / "maps"),
                "--candidates", str(set_a / "candidates.parquet"), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    ours = pq.read_table(out).to_pandas().set_index(["scene_token", "candidate_id"]).sort_index()
    official = pq.read_table(set_a / "expected.parquet").to_pandas().set_index(["scene_token", "candidate_id"]).sort_index()
    assert ours.index.equals(official.index) and ours["valid"].all()
    for column in SUB_SCORES:
        assert_same_scores(ours[column], official[column], column)
    # provenance agrees with the official scorer's diagnostics
    assert_same_scores(ours["progress_m"], official["progress_raw_pred"], "progress_m")
    assert_same_scores(ours["collision_step"].astype("float").fillna(np.inf), official["collision_time_idx"], "collision_step", 0)
    assert_same_scores(ours["ttc_step"].astype("float").fillna(np.inf), official["ttc_time_idx"], "ttc_step", 0)
    # the metric cache's PDM-Closed reference is the official one
    closed = {r["scene_token"]: r for r in pq.read_table(set_a / "pdm_closed.parquet").to_pylist()}
    cache_dir = next((tmp_path / ".clear_data_cache").iterdir())
    for row in pq.ParquetDataset(cache_dir / "metric_cache_v1").read().to_pylist():
        ref = closed[row["scene_token"]]
        np.testing.assert_allclose(row["pdm_closed_poses"], ref["pdm_closed_rear_axle"], atol=1e-9)
        assert row["route_lane_ids"] == ref["route_lane_ids"]
