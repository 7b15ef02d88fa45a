"""The metrics a pool can be labelled with, by name: ``pdms`` (NAVSIM v1.1) and ``epdms`` (NAVSIM v2).

Each entry names its metric-cache table, how to read it, and which columns it writes. Column
names are fixed here (``<metric>_<sub-score>``, the aggregate as ``<metric>``) so the table
schemas hold both metric sets whichever were computed; a set that was not computed is null.

Pools use the official pairing of each candidate with the PDM-Closed reference for EP. EPDMS in
a pool has no EC: EC pairs candidate k with candidate k of the preceding scene, and pool
candidates of two scenes are unrelated draws, so ``epdms_ec`` is NaN and EPDMS uses the
14-weight denominator, as the official one-stage evaluation does without a previous frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pyarrow as pa

from clear_data.errors import ConfigError

METRIC_CHOICES = {"pdms": ("pdms",), "epdms": ("epdms",), "both": ("pdms", "epdms")}

# (sub-score, ..., aggregate) per metric: float64 columns "<metric>_<name>", the aggregate "<metric>"
SCORES = {
    "pdms": ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms"),
    "epdms": ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms"),
}
# provenance columns "<metric>_<name>" and their Arrow types; integer steps are null when absent (-1)
PROVENANCE = {
    "pdms": (("progress_m", pa.float64()), ("collision_step", pa.int64()), ("collision_token", pa.string()),
             ("ttc_step", pa.int64()), ("off_road_step", pa.int64())),
    "epdms": (("progress_m", pa.float64()), ("collision_step", pa.int64()), ("collision_token", pa.string()),
              ("ttc_step", pa.int64()), ("off_road_step", pa.int64()), ("red_light_step", pa.int64())),
}
VERSIONS = {"pdms": "NAVSIM v1.1 PDMS", "epdms": "NAVSIM v2 EPDMS"}


def column(metric: str, name: str) -> str:
    return metric if name == metric else f"{metric}_{name}"


@dataclass(frozen=True)
class PoolMetric:
    name: str  # column prefix, --metrics value
    version: str  # human-readable metric version written into docs and the manifest
    cache_version: str  # `clear-data metric-cache --version …` that writes its cache
    cache_table: str
    read_caches: Callable[[pa.Table], list]  # cache table rows → cache records (with .scene_token)
    context: Callable[[Any], Any]  # cache → scoring context (once per scene)
    score: Callable[[Any, np.ndarray, Any], Any]  # (cache, poses (N, 8, 3), context) → record of (N,) arrays

    @property
    def scores(self) -> tuple[str, ...]:
        return SCORES[self.name]

    @property
    def provenance(self) -> tuple[tuple[str, pa.DataType], ...]:
        return PROVENANCE[self.name]


def _pdms() -> PoolMetric:
    from clear_data.pdm.scoring.evaluate import score_candidates, scoring_context
    from clear_data.pdm.cache.metric_cache import caches_from_table

    return PoolMetric("pdms", VERSIONS["pdms"], "navsim_v1", "metric_cache_v1", caches_from_table, scoring_context,
                      lambda cache, poses, context: score_candidates(cache, poses, context=context))


def _epdms(human_filter: bool) -> PoolMetric:
    try:
        from clear_data.pdm.scoring.evaluate_v2 import score_candidates_v2, scoring_context_v2
        from clear_data.pdm.cache.metric_cache_v2 import caches_v2_from_table
    except ImportError as exc:  # the v2 path is optional until it lands
        raise ConfigError(f"--metrics epdms needs the NAVSIM v2 scorer (clear_data.pdm.scoring.evaluate_v2): {exc}") from exc

    def score(cache, poses, context):
        return score_candidates_v2(cache, poses, human_filter=human_filter, context=context)

    return PoolMetric("epdms", VERSIONS["epdms"], "navsim_v2", "metric_cache_v2", caches_v2_from_table,
                      scoring_context_v2, score)


def pool_metrics(choice: str, human_filter: bool = True) -> tuple[PoolMetric, ...]:
    """``--metrics pdms|epdms|both`` → the metric entries, pdms first."""
    if choice not in METRIC_CHOICES:
        raise ConfigError(f"--metrics must be one of {sorted(METRIC_CHOICES)}, got {choice!r}")
    builders = {"pdms": _pdms, "epdms": lambda: _epdms(human_filter)}
    return tuple(builders[name]() for name in METRIC_CHOICES[choice])


def score_columns(metric: PoolMetric, record, rows: slice | np.ndarray) -> dict[str, np.ndarray]:
    """Sub-scores and provenance of ``rows`` of a scorer record, keyed by column name."""
    out = {column(metric.name, name): np.asarray(getattr(record, name), dtype=np.float64)[rows] for name in metric.scores}
    for name, dtype in metric.provenance:
        out[column(metric.name, name)] = np.asarray(getattr(record, name))[rows]
    return out
