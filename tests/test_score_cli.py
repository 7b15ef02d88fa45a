"""`clear-data score` contract: input columns, output columns, malformed input refused whole."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from clear_data.tables import load_schema
from pipelines.cli import main as cli


@pytest.fixture(scope="module")
def scenes(world_dataset):
    return world_dataset.read("scenes", columns=["scene_token", "future_poses"]).to_pylist()[:3]


def _write(path, tokens, ids, poses):
    pq.write_table(pa.table({"scene_token": pa.array(tokens, pa.string()), "candidate_id": pa.array(ids, pa.int64()),
                             "poses": pa.array(poses, pa.list_(pa.list_(pa.float64())))}), path)
    return path


def test_scores_and_output_contract(world, world_dataset, scenes, tmp_path, capsys):
    tokens = [s["scene_token"] for s in scenes for _ in range(2)]
    expert = [s["future_poses"] for s in scenes]
    poses = [p for e in expert for p in (e, (np.asarray(e) * [0.5, 0.5, 1.0]).tolist())]
    src = _write(tmp_path / "c.parquet", tokens, [7, 3] * len(scenes), poses)
    out = tmp_path / "out.parquet"
    # the logs-and-maps form ingests and caches on its own; a second call reuses the cache
    args = ["score", "--navsim-logs", str(world / "navsim_logs"), "--maps-root", str(world / "maps"),
            "--candidates", str(src), "--out", str(out)]
    assert cli(args) == 0
    table = pq.read_table(out)
    assert table.schema.names == load_schema("scores_pdms").names
    assert table.num_rows == len(tokens) and all(table.column("valid").to_pylist())
    first = table.column("pdms").to_pylist()
    assert cli(args) == 0 and pq.read_table(out).column("pdms").to_pylist() == first
    pdms = np.asarray(first)
    np.testing.assert_allclose(pdms, (table["nc"].to_numpy() * table["dac"].to_numpy()
                                      * (5 * table["ep"].to_numpy() + 5 * table["ttc"].to_numpy() + 2 * table["comfort"].to_numpy()) / 12))
    # the dataset form gives the same numbers
    out2 = tmp_path / "out2.parquet"
    assert cli(["score", "--dataset", str(world_dataset.root), "--candidates", str(src), "--out", str(out2)]) == 0
    assert pq.read_table(out2).column("pdms").to_pylist() == first


def test_epdms_output_contract(world_dataset, scenes, tmp_path):
    """v2 columns; ``ec`` is NaN (not null) without pairs and a number with ``--ec-pairs same-id``."""
    tokens = [s["scene_token"] for s in scenes]
    src = _write(tmp_path / "c.parquet", tokens, [0] * len(tokens), [s["future_poses"] for s in scenes])
    base = ["score", "--metric", "epdms", "--dataset", str(world_dataset.root), "--candidates", str(src)]
    assert cli(base + ["--out", str(tmp_path / "alone.parquet")]) == 0
    alone = pq.read_table(tmp_path / "alone.parquet")
    assert alone.schema.names == load_schema("scores_epdms").names
    assert alone["ec"].null_count == 0 and np.isnan(alone["ec"].to_numpy()).all()
    t = alone.to_pydict()
    multiplicative = np.prod([t[k] for k in ("nc", "dac", "ddc", "tlc")], axis=0)
    weighted = (5 * np.asarray(t["ep"]) + 5 * np.asarray(t["ttc"]) + 2 * np.asarray(t["lk"]) + 2 * np.asarray(t["hc"])) / 14
    np.testing.assert_allclose(t["epdms"], multiplicative * weighted)
    assert cli(base + ["--ec-pairs", "same-id", "--out", str(tmp_path / "paired.parquet")]) == 0
    ec = pq.read_table(tmp_path / "paired.parquet")["ec"].to_numpy()
    assert np.isfinite(ec).sum() == len(tokens) - 1  # consecutive scenes of one log: all but the first are paired


@pytest.mark.parametrize("case, message", [
    ("nan", "pose 2 is"),
    ("inf", "pose 2 is"),
    ("count", "poses must be 8 x [x, y, heading] (got 7 poses)"),
    ("unknown", "unknown scene token"),
    ("duplicate", "duplicate of row 0"),
])
def test_malformed_input_named_error_nothing_written(world_dataset, scenes, tmp_path, capsys, case, message):
    token = scenes[0]["scene_token"]
    good = scenes[0]["future_poses"]
    tokens, ids, poses = [token, token, token], [0, 1, 2], [good, good, good]
    if case in ("nan", "inf"):
        poses[1] = [list(p) for p in good]
        poses[1][2][1] = float(case)
    elif case == "count":
        poses[2] = good[:7]
    elif case == "unknown":
        tokens[1] = "ffffffffffffffff"
    else:
        ids[2] = 0
    src = _write(tmp_path / "bad.parquet", tokens, ids, poses)
    out = tmp_path / "out.parquet"
    assert cli(["score", "--dataset", str(world_dataset.root), "--candidates", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "row " in err
    assert not out.exists()
