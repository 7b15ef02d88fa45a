"""End to end against the official NAVSIM v2 one-stage scores through `clear-data score --metric epdms`."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from pipelines.cli import main as cli
from tests.conftest import assert_same_scores

SUB_SCORES = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")


def _score(set_a, tmp_path, *extra):
    out = tmp_path / "scores.parquet"
    code = cli(["score", "--metric", "epdms", "--navsim-logs", str(set_a / "navsim_logs"), "--maps-root", str(set_a / "maps"),
                "--candidates", str(set_a / "candidates.parquet"), "--out", str(out), *extra])
    assert code == 0
    ours = pq.read_table(out).to_pandas().set_index(["scene_token", "candidate_id"]).sort_index()
    official = pq.read_table(set_a / "expected_v2.parquet").to_pandas().set_index(["scene_token", "candidate_id"]).sort_index()
    assert ours.index.equals(official.index) and ours["valid"].all()
    return ours, official


@pytest.fixture(scope="module")
def shared_tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("v2")


def test_epdms_without_ec_pairs(set_a, shared_tmp):
    ours, official = _score(set_a, shared_tmp)
    for column in SUB_SCORES:
        assert_same_scores(ours[column], official[column], column)
    assert ours["ec"].isna().all()
    assert_same_scores(ours["epdms"], official["epdms_ec_nan"], "epdms")


def test_epdms_with_same_id_ec_pairs(set_a, shared_tmp):
    ours, official = _score(set_a, shared_tmp, "--ec-pairs", "same-id")
    assert_same_scores(ours["ec"], official["ec"], "ec")
    assert_same_scores(ours["epdms"], official["epdms"], "epdms")
    assert ours["ec"].notna().sum() == official["ec"].notna().sum() == 302


def test_human_filter_off_gives_raw_metrics(set_a, shared_tmp):
    ours, official = _score(set_a, shared_tmp, "--human-filter", "off")
    for column in SUB_SCORES[:4] + ("ttc", "lk", "hc"):
        assert_same_scores(ours[column], official[f"raw_{column}"], column)
