"""Candidate pools: generators, the scheme grid, per-scene pools scored with PDMS/EPDMS, k_opt labels."""

from clear_data.pools.drift_pca import DriftPcaConfig, DriftPcaGenerator
from clear_data.pools.generator import (
                                        GENERATORS,
                                        Generated,
                                        Generator,
                                        GeneratorScene,
                                        GeneratorSpec,
                                        build_generator,
                                        register_generator,
)
from clear_data.pools.labels import (
                                        KOptRule,
                                        SchemeStats,
                                        k_opt,
                                        scheme_geometry,
                                        scheme_stats,
                                        scheme_values,
)
from clear_data.pools.metrics import CHOICES, pool_versions
from clear_data.pools.pool import ScenePool, build_pool
from clear_data.pools.schemes import (
                                        DEFAULT_ALPHAS,
                                        DEFAULT_SIZES,
                                        Scheme,
                                        SchemeGrid,
                                        scheme_seed,
)

__all__ = [
    "DEFAULT_ALPHAS", "DEFAULT_SIZES", "DriftPcaConfig", "DriftPcaGenerator", "GENERATORS", "Generated", "Generator",
    "GeneratorScene", "GeneratorSpec", "KOptRule", "CHOICES", "ScenePool", "Scheme", "SchemeGrid",
    "SchemeStats", "build_generator", "build_pool", "k_opt", "pool_versions", "register_generator", "scheme_geometry",
    "scheme_seed", "scheme_stats", "scheme_values",
]
