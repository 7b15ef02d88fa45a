"""Candidate pools: generators, the scheme grid, per-scene pools scored with PDMS/EPDMS, k_opt labels."""

from clear_data.pools.drift_pca import DriftPcaConfig, DriftPcaGenerator
from clear_data.pools.generator import Generated, Generator, GeneratorSpec, OracleScene
from clear_data.pools.labels import KOptRule, SchemeStats, k_opt, scheme_geometry, scheme_stats, scheme_values, tie_values
from clear_data.pools.metrics import CHOICES, pool_versions
from clear_data.pools.pool import ScenePool, build_pool
from clear_data.pools.schemes import DEFAULT_ALPHAS, DEFAULT_SIZES, Scheme, SchemeGrid, scheme_seed
from clear_data.pools.shard import TABLES, PoolPlan, pool_log, pools_stage

__all__ = [
    "CHOICES", "DEFAULT_ALPHAS", "DEFAULT_SIZES", "DriftPcaConfig", "DriftPcaGenerator", "Generated", "Generator",
    "GeneratorSpec", "KOptRule", "OracleScene", "PoolPlan", "ScenePool", "Scheme", "SchemeGrid", "SchemeStats", "pools_stage",
    "TABLES", "build_pool", "k_opt", "pool_log", "pool_versions", "scheme_geometry", "scheme_seed", "scheme_stats",
    "scheme_values", "tie_values",
]
