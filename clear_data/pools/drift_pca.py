"""``drift-pca``: CLEAR's attraction rule applied in PCA-coefficient space, without a network.

CLEAR's drift step moves a generated sample x_i by A_i = (1 − α)·V_pos(i) + α·V_GT: towards the
positive it is softly assigned to and towards the expert. Here the "generated sample" is a draw
from the expert prior and the step is taken to its target, all in the coefficients c of the
frozen PCA basis (whitened by the per-component expert std σ_k = √λ_k):

1. x_i ~ N(0, diag λ) — the prior of expert coefficients (the basis is centred on their mean);
2. soft assignment: j_i ~ softmax_j(−d²(x_i, c_pos,j) / τ) with d² the whitened squared
   distance averaged over components, sampled by the Gumbel-max trick (τ = ``temperature``;
   large τ → uniform over the positives, small τ → the positive nearest the draw);
3. c_i = (1 − α)·c_pos,j_i + α·c_GT + s(α)·σ ⊙ ε_i,  ε_i ~ N(0, I),
   s(α) = noise_min + (noise_max − noise_min)·(1 − α)^noise_power — noise shrinks as α → 1;
4. decode c_i with the basis → 8 poses.

A scene without positives (flagged by the positives stage) attracts every candidate to the
expert instead (c_pos = c_GT, anchor −1): its pool is the jittered expert, spread shrinking with α.
The random stream is drawn in a fixed order (x, Gumbel, ε) from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

from clear_data.errors import ConfigError
from clear_data.pools.generator import (
    Generated,
    GeneratorScene,
    GeneratorSpec,
    check_request,
    register_generator,
)
from clear_data.trajectory.pca import PcaBasis, decode, encode

NAME = "drift-pca"
_MIN_STD = 1e-6  # floor of σ_k so a degenerate component cannot divide by zero


@dataclass(frozen=True)
class DriftPcaConfig:
    temperature: float = 1.0  # τ of the soft assignment, in whitened squared-distance units
    noise_max: float = 0.15  # noise std at α = 0, in units of each component's expert std
    noise_min: float = 0.01  # noise std at α = 1
    noise_power: float = 1.0  # shape of the decay in (1 − α)

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise ConfigError(f"drift-pca temperature must be > 0, got {self.temperature}")
        if not 0 <= self.noise_min <= self.noise_max:
            raise ConfigError(f"drift-pca needs 0 <= noise_min <= noise_max, got {self.noise_min}, {self.noise_max}")
        if not self.noise_power > 0:
            raise ConfigError(f"drift-pca noise_power must be > 0, got {self.noise_power}")

    def noise(self, alpha: float) -> float:
        return self.noise_min + (self.noise_max - self.noise_min) * (1.0 - alpha) ** self.noise_power


def basis_fingerprint(basis: PcaBasis) -> str:
    digest = hashlib.sha256()
    for array in (basis.mean, basis.components, basis.explained_variance):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    digest.update(repr((basis.heading_scale_m, basis.num_poses)).encode())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class DriftPcaGenerator:
    basis: PcaBasis
    config: DriftPcaConfig = DriftPcaConfig()
    name: str = NAME

    def describe(self) -> dict[str, Any]:
        return {"generator": self.name, **asdict(self.config), "pca_basis": basis_fingerprint(self.basis),
                "n_components": self.basis.n_components}

    def generate(self, scene: GeneratorScene, alpha: float, n: int, seed: int) -> Generated:
        check_request(alpha, n)
        std = np.maximum(np.sqrt(self.basis.explained_variance), _MIN_STD)  # (K,)
        c_gt = encode(scene.expert[None], self.basis)  # (1, K)
        if scene.num_positives:
            c_pos = encode(scene.positives, self.basis)  # (P, K)
        else:
            c_pos = c_gt
        rng = np.random.default_rng(seed)
        k = self.basis.n_components
        draw = rng.standard_normal((n, k)) * std  # (n, K) prior sample x_i
        d2 = (((draw[:, None, :] - c_pos[None]) / std) ** 2).mean(axis=-1)  # (n, P)
        gumbel = rng.gumbel(size=d2.shape)  # (n, P)
        anchor = np.argmax(-d2 / self.config.temperature + gumbel, axis=1)  # (n,)
        eps = rng.standard_normal((n, k))  # (n, K)
        coeff = (1.0 - alpha) * c_pos[anchor] + alpha * c_gt + self.config.noise(alpha) * std * eps  # (n, K)
        poses = decode(coeff, self.basis)  # (n, 8, 3)
        anchor = anchor.astype(np.int64) if scene.num_positives else np.full(n, -1, dtype=np.int64)
        return Generated(poses, anchor, coeff)


def _build(resources: Mapping[str, Any], params: Mapping[str, Any]) -> DriftPcaGenerator:
    known = set(DriftPcaConfig.__dataclass_fields__)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ConfigError(f"drift-pca: unknown parameters {unknown}; known {sorted(known)}")
    return DriftPcaGenerator(resources["pca_basis"], DriftPcaConfig(**{k: float(v) for k, v in params.items()}))


register_generator(GeneratorSpec(NAME, ("pca_basis",), _build))
