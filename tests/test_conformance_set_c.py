"""End to end against set_c: official NAVSIM scores on a world made by our own synth (its files copied).

set_c holds tracks dead ahead of the ego, where the official ahead/behind test hinges on the last
bit of a dot product (README, "Scoring notes"). The official result there also depends on the CPU
(AVX512 trigonometry); we reproduce the portable arithmetic, so every candidate must equal the
portable expectation in every column.
"""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from pipelines.cli import main as cli
from tests.conftest import assert_same_scores

COLUMNS = {"pdms": ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms"),
           "epdms": ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")}
PORTABLE = {"pdms": "expected_portable.parquet", "epdms": "expected_v2_portable.parquet"}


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
    official = _frame(set_c / PORTABLE[metric])
    assert ours.index.equals(official.index) and ours["valid"].all()
    for column in COLUMNS[metric]:
        assert_same_scores(ours[column], official[column], column)
