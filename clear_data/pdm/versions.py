"""The metric versions — NAVSIM v1.1 PDMS and NAVSIM v2 EPDMS — as data, in one registry.

A :class:`MetricVersion` is everything that differs between the two: the constants, the metric
cache (table and builder), the per-proposal sub-scores and how they combine (multiplicative ones,
weights in the official summation order, the EP rule), the human penalty filter and extended
comfort (v2), the output columns and schema. Scoring code takes a version and never branches on
its name. One spelling per version everywhere: ``pdms`` / ``epdms`` (CLI values, table values,
column prefixes); the older spellings are accepted as aliases.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Callable

import numpy as np
import pyarrow as pa

from clear_data.errors import ConfigError
from clear_data.jobs.stage import Stage
from clear_data.maps.api import MapApi
from clear_data.pdm.cache.metric_cache import MetricCache, build_metric_cache
from clear_data.pdm.cache.metric_cache_v2 import build_metric_cache_v2
from clear_data.pdm.cache.table import V1_TABLE, V2_TABLE
from clear_data.pdm.config import NAVSIM_V1, NAVSIM_V2, PdmConfig
from clear_data.pdm.records import SceneInputs
from clear_data.pdm.scoring.aggregate import ep_v1, ep_v2, weighted_score
from clear_data.pdm.scoring.batch import MetricResult, ScoringContext, SimulatedBatch
from clear_data.pdm.scoring.evaluate import pool_scores
from clear_data.pdm.scoring.metrics.collision import no_at_fault_collision
from clear_data.pdm.scoring.metrics.comfort import comfort
from clear_data.pdm.scoring.metrics.drivable_area import drivable_area_compliance
from clear_data.pdm.scoring.metrics.driving_direction import driving_direction_compliance
from clear_data.pdm.scoring.metrics.history_comfort import history_comfort
from clear_data.pdm.scoring.metrics.lane_keeping import lane_keeping
from clear_data.pdm.scoring.metrics.traffic_light import traffic_light_compliance
from clear_data.pdm.scoring.metrics.ttc import time_to_collision
from clear_data.pdm.spatial.drivable import DrivableIndex


@dataclass(frozen=True)
class SubScore:
    """One per-proposal sub-score: a pure function of the batch, and where its provenance goes."""

    name: str
    compute: Callable[[SimulatedBatch], MetricResult]
    step_column: str | None = None  # output column of its first-failure step
    token_column: str | None = None  # output column of the object responsible


ProgressRule = Callable[[np.ndarray, np.ndarray, object, float], np.ndarray]  # (raw, multiplicative, reference, threshold)
CacheBuilder = Callable[[SceneInputs, MapApi, PdmConfig, Callable], tuple[MetricCache, DrivableIndex]]


@dataclass(frozen=True)
class MetricVersion:
    name: str  # "pdms" | "epdms": --metric value, column prefix, value in every table
    label: str  # for people: summaries, docs, figure titles
    config: PdmConfig  # every constant
    cache_table: str  # the metric cache it scores against (also that stage's name)
    cache_builder: CacheBuilder
    sub_scores: tuple[SubScore, ...]
    multiplicative: tuple[str, ...]  # product in front of the weighted mean
    weighted: tuple[tuple[str, float], ...]  # (metric, weight) in the official summation order
    progress: ProgressRule  # EP normalisation
    columns: tuple[str, ...]  # output order of the sub-scores and the aggregate (named ``name``)
    provenance: tuple[tuple[str, pa.DataType], ...]  # progress and first-failure columns of every output
    output_schema: str  # declared schema of `clear-data score` output
    filtered: tuple[str, ...] = ()  # metrics the human penalty filter may reset (v2)
    extended_comfort: bool = False  # EC against the preceding scene (v2)
    aliases: tuple[str, ...] = field(default=())

    @property
    def human_filter(self) -> bool:
        return bool(self.filtered)

    @property
    def scores(self) -> tuple[str, ...]:
        """Sub-score columns (without the aggregate)."""
        return tuple(c for c in self.columns if c != self.name)

    def aggregate(self, values: dict[str, np.ndarray]) -> np.ndarray:
        return weighted_score(values, self.multiplicative, self.weighted)

    def proposal_scorer(self, states: np.ndarray, context: ScoringContext) -> np.ndarray:
        """PDM-Closed's ranking of its proposals under this version (the cache builder's scorer)."""
        return pool_scores(self, states, context)[self.name]

    @property
    def cache_stage(self) -> Stage:
        """The metric-cache stage of this version (its name is the table's)."""
        return Stage(self.cache_table, (self.cache_table, "failures"), f"clear-data metric-cache --version {self.name}")

    def build_cache(self, scene: SceneInputs, map_api: MapApi) -> tuple[MetricCache, DrivableIndex]:
        return self.cache_builder(scene, map_api, self.config, self.proposal_scorer)


_STEPS = (("progress_m", pa.float64()), ("collision_step", pa.int64()), ("collision_token", pa.string()),
          ("ttc_step", pa.int64()), ("off_road_step", pa.int64()))
_NC = SubScore("nc", no_at_fault_collision, "collision_step", "collision_token")
_DAC = SubScore("dac", drivable_area_compliance, "off_road_step")

PDMS = MetricVersion(
    name="pdms", label="NAVSIM v1.1 PDMS", config=NAVSIM_V1, cache_table=V1_TABLE, cache_builder=build_metric_cache,
    sub_scores=(_NC, _DAC,
                SubScore("ddc", driving_direction_compliance),
                SubScore("ttc", time_to_collision, "ttc_step"),
                SubScore("comfort", comfort)),
    multiplicative=("nc", "dac"),
    weighted=(("ep", 5.0), ("ttc", 5.0), ("comfort", 2.0), ("ddc", 0.0)),  # DDC reported, weight 0 in v1.1
    progress=ep_v1,
    columns=("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms"),
    provenance=_STEPS, output_schema="scores_pdms",
    aliases=("navsim_v1", "v1", "pdms_navsim_v1.1"),
)

EPDMS = MetricVersion(
    name="epdms", label="NAVSIM v2 EPDMS (one-stage)", config=NAVSIM_V2, cache_table=V2_TABLE,
    cache_builder=build_metric_cache_v2,
    sub_scores=(_NC, _DAC,
                SubScore("ddc", partial(driving_direction_compliance, outside_intersections=True)),
                SubScore("tlc", traffic_light_compliance, "red_light_step", "red_light_token"),
                SubScore("ttc", partial(time_to_collision, lookahead_within_horizon=True), "ttc_step"),
                SubScore("lk", lane_keeping),
                SubScore("hc", history_comfort)),
    multiplicative=("nc", "dac", "ddc", "tlc"),
    weighted=(("ep", 5.0), ("ttc", 5.0), ("lk", 2.0), ("hc", 2.0), ("ec", 2.0)),  # EC NaN → weight 0 (/ 14)
    progress=ep_v2,
    columns=("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms"),
    provenance=_STEPS + (("red_light_step", pa.int64()),), output_schema="scores_epdms",
    filtered=("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc"),
    extended_comfort=True,
    aliases=("navsim_v2", "v2", "epdms_navsim_v2_one_stage"),
)

METRICS: dict[str, MetricVersion] = {v.name: v for v in (PDMS, EPDMS)}


def metric_version(name: str) -> MetricVersion:
    """The version named ``name`` or one of its aliases; a named error listing the choices otherwise."""
    for version in METRICS.values():
        if name == version.name or name in version.aliases:
            return version
    choices = ", ".join(f"{v.name} (aliases {', '.join(v.aliases)})" for v in METRICS.values())
    raise ConfigError(f"unknown metric version {name!r}; choose {choices}")
