"""End to end against set_c: official NAVSIM scores on a world made by our own synth (its files copied).

set_c holds tracks dead ahead of the ego, where the official ahead/behind test hinges on the last
bit of a dot product (README, "Scoring notes"). A candidate agrees when it equals the official
run with AVX512 trigonometry or the portable one; the issue asks ≥ 99.95% on every column.
"""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipelines.cli import main as cli

COLUMNS = {"pdms": ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms"),
           "epdms": ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")}
EXPECTED = {"pdms": ("expected.parquet", "expected_portable.parquet"),
            "epdms": ("expected_v2.parquet", "expected_v2_portable.parquet")}


def _frame(path):
    return pq.read_table(path).to_pandas().set_index(["scene_token", "candidate_id"]).sort_index()


@pytest.fixture(scope="module")
def scored(set_c, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("set_c")
    out = {}
    for metric, extra in (("pdms", []), ("epdms", ["--ec-pairs", "same-id"])):
        path = tmp / f"{metric}.parquet"
        code = cli(["score", "--metric", metric, "--navsim-logs", str(set_c / "navsim_logs"), "--maps-root", str(set_c / "maps"),
                    "--candidates", str(set_c / "candidates.parquet"), "--out", str(path), *extra])
        assert code == 0
        out[metric] = _frame(path)
    return out


@pytest.mark.parametrize("metric", ["pdms", "epdms"])
def test_set_c_matches_official(set_c, scored, metric):
    ours = scored[metric]
    official = [_frame(set_c / name) for name in EXPECTED[metric]]
    assert ours.index.equals(official[0].index) and ours["valid"].all()
    for column in COLUMNS[metric]:
        agree = np.zeros(len(ours), dtype=bool)
        for expected in official:
            agree |= np.isclose(ours[column].astype(float), expected[column].astype(float), rtol=0, atol=1e-9, equal_nan=True)
        assert agree.mean() >= 0.9995, (column, ours.index[~agree].tolist()[:10])
