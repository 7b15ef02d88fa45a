"""The pool job's pure rules: scheme statistics and the k_opt rule on hand-made tables, the
documented config defaults, and schema docs naming the metric version of every score column."""

from __future__ import annotations

import numpy as np
import pytest

from clear_data.errors import ConfigError, ShapeError
from clear_data.pools import KOptRule, SchemeGrid, k_opt, scheme_stats, scheme_values, tie_values
from clear_data.pools.labels import SchemeStats
from clear_data.tables import load_schema

TABLES = ("candidates", "schemes", "labels")


def test_scheme_stats_on_a_hand_made_pool():
    score = np.array([0.9, 0.1, 0.5, 0.0, 1.0, 1.0, 0.2, 0.3, 0.4, 0.6, 0.7])
    nc = np.array([1, 0, 1, 0, 1, 1, 1, 0.5, 1, 1, 1])
    dac = np.array([1, 1, 0, 1, 1, 1, 1, 1, 1, 0, 1])
    index = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2])
    stats = scheme_stats(score, nc, dac, index, 4)
    np.testing.assert_allclose(stats.max[:3], [0.9, 1.0, 0.7])
    np.testing.assert_allclose(stats.mean[:3], [0.375, 1.0, 0.44])
    np.testing.assert_allclose(stats.top5_mean[:3], [0.375, 1.0, 0.44])  # ≤ 5 candidates: all of them
    np.testing.assert_allclose(stats.share_nc0[:3], [0.5, 0.0, 0.0])  # NC = 0.5 is not NC = 0
    np.testing.assert_allclose(stats.share_dac0[:3], [0.25, 0.0, 0.2])
    assert np.isnan(stats.max[3]) and np.isnan(stats.mean[3])  # an empty scheme
    many = scheme_stats(np.arange(8.0), np.ones(8), np.ones(8), np.zeros(8, int), 1)
    assert many.top5_mean[0] == pytest.approx(5.0)  # mean of 7, 6, 5, 4, 3


def test_k_opt_on_hand_made_scheme_tables():
    sizes = np.array([16, 16, 64, 64, 256, 256])
    values = np.array([
        [0.7, 0.8, 0.9, 0.85, 0.95, 0.9],  # plain maximum: scheme 4
        [0.9, 0.8, 0.9, 0.9, 0.9, 0.7],  # tie at 0.9 → cheapest N (16), scheme 0
        [0.5, 0.6, 0.6, 0.6, 0.6, 0.6],  # tie among 16/64/256 → N = 16, scheme 1
        [0.2, 0.2, 0.2, 0.2, 0.2, 0.2],  # all tied → scheme 0
    ])
    assert k_opt(values, sizes).tolist() == [4, 0, 1, 0]
    assert k_opt(values[0], sizes) == 4  # one scene
    assert k_opt(values, sizes, tie_tolerance=0.06).tolist() == [2, 0, 1, 0]  # 0.9 ties 0.95 within 0.06
    stats = SchemeStats(max=values, mean=values / 2, top5_mean=values, share_nc0=values * 0, share_dac0=values * 0)
    priced = scheme_values(stats, sizes, KOptRule(cost_per_candidate=1e-3))  # 0.95 − 0.256 < 0.9 − 0.064
    assert k_opt(priced, sizes).tolist() == [2, 0, 1, 0]
    assert k_opt(scheme_values(stats, sizes, KOptRule(value="mean")), sizes).tolist() == [4, 0, 1, 0]
    unsorted = np.array([64, 16, 256, 16, 64, 256])  # cheapness is by N, not by position
    assert k_opt(np.array([0.5, 0.5, 0.5, 0.5, 0.4, 0.1]), unsorted) == 1
    with pytest.raises(ShapeError, match="NaN"):
        k_opt(np.array([[0.1, np.nan, 0, 0, 0, 0]]), sizes)
    with pytest.raises(ConfigError):
        KOptRule(value="median")


def test_ties_are_broken_by_the_secondary_value_then_by_cost():
    """Saturated scenes (best candidate 1.0 in every scheme) pick the scheme whose candidates are best on the whole."""
    sizes = np.array([16, 16, 64, 64])
    best = np.array([[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 0.9], [1.0, 1.0, 1.0, 1.0]])
    mean = np.array([[0.6, 0.9, 0.8, 0.9], [0.6, 0.7, 0.95, 0.99], [0.5, 0.5, 0.5, 0.5]])
    assert k_opt(best, sizes).tolist() == [0, 0, 0]  # the paper's rule alone: the cheapest scheme
    assert k_opt(best, sizes, secondary=mean).tolist() == [1, 2, 0]  # 0.9 twice → cheaper; 0.99 is not tied; all equal → 0
    stats = SchemeStats(max=best, mean=mean, top5_mean=best, share_nc0=best * 0, share_dac0=best * 0)
    assert tie_values(stats, KOptRule()).tolist() == mean.tolist()  # the default tie-break is the mean
    assert tie_values(stats, KOptRule(tie_break="none")) is None
    with pytest.raises(ConfigError, match="tie_break"):
        KOptRule(tie_break="luck")


def test_config_file_defaults_match_the_documented_defaults(tmp_path):
    from dataclasses import asdict

    from pipelines.pools import PoolsConfig

    config = PoolsConfig.from_toml(tmp_path)
    assert config.grid == SchemeGrid() and config.grid.total_candidates == 2016  # the paper's grid, from the dataclass
    assert config.rule == KOptRule() and config.generator == "drift-pca" and config.metric == "pdms"
    assert config.generator_params == {} and config.rule.tie_break == "mean"
    assert PoolsConfig.from_toml(tmp_path, metric="both", workers=None).metric == "both"
    with pytest.raises(ConfigError):
        PoolsConfig.from_toml(tmp_path, metric="bogus")
    user = tmp_path / "mine.toml"  # a user file overrides any subset of keys
    user.write_text('seed = 7\n[k_opt]\ntie_break = "none"\n[generators.drift-pca]\ntemperature = 2.0\n')
    mine = PoolsConfig.from_toml(tmp_path, user)
    assert mine.seed == 7 and mine.rule.tie_break == "none" and mine.generator_params == {"temperature": 2.0}
    assert mine.metric == "pdms" and asdict(mine.grid) == asdict(SchemeGrid())


def test_schema_docs_name_the_metric_version():
    for table in TABLES:
        schema = load_schema(table)
        for f in schema.fields:
            name = f.name.removeprefix("expert_")
            if name.startswith("pdms"):
                assert "NAVSIM v1.1 PDMS" in f.doc and f.nullable, f.name
            if name.startswith("epdms"):
                assert "NAVSIM v2 EPDMS" in f.doc and f.nullable, f.name
        assert "metrics" in schema.names
