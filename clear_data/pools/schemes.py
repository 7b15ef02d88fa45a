"""The scheme grid k = (α_k, N_k) and the per-(scene, scheme) seeds.

Default grid (CLEAR): N ∈ {16, 64, 256} × α ∈ {0, 0.25, 0.5, 0.75, 0.9, 1} = 18 schemes and
16·6 + 64·6 + 256·6 = 2,016 candidates per scene. The paper gives six α levels but not their values;
these hold its fixed scheme (α = 0.5, N = 64), so the scorer trains on the pools that the ablation's
fixed rows rank and the scheduler can choose that scheme, and they are denser towards α = 1, where
the candidates tighten around the expert. Scheme ids run cheapest first — by N, then
by α — so "ties go to the cheaper scheme" is "ties go to the smaller id".

Seeds hash (base seed, generator, scene token, α, N) with SHA-256 (never Python's salted
``hash``), so a scheme's candidates do not depend on the rest of the grid, the shard a scene
lands in, the worker count or the backend.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from clear_data.errors import ConfigError

DEFAULT_ALPHAS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)
DEFAULT_SIZES: tuple[int, ...] = (16, 64, 256)


@dataclass(frozen=True)
class Scheme:
    scheme_id: int
    alpha: float  # attraction to the expert: 0 = positives only, 1 = expert only
    n: int  # candidates drawn


@dataclass(frozen=True)
class SchemeGrid:
    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    sizes: tuple[int, ...] = DEFAULT_SIZES

    def __post_init__(self) -> None:
        alphas = tuple(float(a) for a in self.alphas)
        sizes = tuple(int(n) for n in self.sizes)
        if not alphas or any(not 0.0 <= a <= 1.0 for a in alphas) or list(alphas) != sorted(set(alphas)):
            raise ConfigError(f"grid.alphas must be distinct, ascending values in [0, 1], got {list(self.alphas)}")
        if not sizes or any(n < 1 for n in sizes) or list(sizes) != sorted(set(sizes)):
            raise ConfigError(f"grid.sizes must be distinct, ascending counts >= 1, got {list(self.sizes)}")
        object.__setattr__(self, "alphas", alphas)
        object.__setattr__(self, "sizes", sizes)

    @property
    def schemes(self) -> tuple[Scheme, ...]:
        return tuple(Scheme(i * len(self.alphas) + j, a, n) for i, n in enumerate(self.sizes) for j, a in enumerate(self.alphas))

    @property
    def num_schemes(self) -> int:
        return len(self.alphas) * len(self.sizes)

    @property
    def total_candidates(self) -> int:
        return len(self.alphas) * sum(self.sizes)

    def scheme_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """α (S,) float64 and N (S,) int64 in scheme-id order."""
        schemes = self.schemes
        return np.array([s.alpha for s in schemes]), np.array([s.n for s in schemes], dtype=np.int64)


def scheme_seed(seed: int, generator: str, scene_token: str, scheme: Scheme) -> int:
    """A 63-bit seed (fits int64 columns) for one scene's candidates under one scheme."""
    key = "\x1f".join(("clear-data/pools/v1", str(int(seed)), generator, scene_token, float(scheme.alpha).hex(), str(scheme.n)))
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") >> 1
