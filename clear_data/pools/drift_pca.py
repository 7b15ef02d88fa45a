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
4. decode c_i with the basis → 8 poses;
5. keep the candidate inside what its attractors span: the final waypoint's forward position x₈
   is linear in c, so the noise of a candidate whose x₈ would leave [min, max] of the positives'
   and the expert's x₈ (widened by ``progress_margin_m``) is scaled down just enough to stay
   inside (the noise-free interpolation always is). Without this, a scene whose attractors all
   stop gets candidates that reverse, which neither a positive nor the expert does.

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
from clear_data.pools.generator import Generated, GeneratorSpec, OracleScene, check_request
from clear_data.positives.table import STAGE as POSITIVES
from clear_data.positives.table import load_positives
from clear_data.tables import Dataset
from clear_data.trajectory.pca import PcaBasis, decode, encode
from clear_data.trajectory.tables import PCA, PCA_SHARD, load_basis

NAME = "drift-pca"
_MIN_STD = 1e-6  # floor of σ_k so a degenerate component cannot divide by zero


@dataclass(frozen=True)
class DriftPcaConfig:
    temperature: float = 1.0  # τ of the soft assignment, in whitened squared-distance units
    noise_max: float = 0.15  # noise std at α = 0, in units of each component's expert std
    noise_min: float = 0.01  # noise std at α = 1
    noise_power: float = 1.0  # shape of the decay in (1 − α)
    progress_margin_m: float = 1.0  # how far the final waypoint may go beyond its attractors' forward span

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise ConfigError(f"drift-pca temperature must be > 0, got {self.temperature}")
        if not 0 <= self.noise_min <= self.noise_max:
            raise ConfigError(f"drift-pca needs 0 <= noise_min <= noise_max, got {self.noise_min}, {self.noise_max}")
        if not self.noise_power > 0:
            raise ConfigError(f"drift-pca noise_power must be > 0, got {self.noise_power}")
        if not self.progress_margin_m >= 0:
            raise ConfigError(f"drift-pca progress_margin_m must be >= 0, got {self.progress_margin_m}")

    def noise(self, alpha: float) -> float:
        return self.noise_min + (self.noise_max - self.noise_min) * (1.0 - alpha) ** self.noise_power


def basis_fingerprint(basis: PcaBasis) -> str:
    digest = hashlib.sha256()
    for array in (basis.mean, basis.components, basis.explained_variance):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    digest.update(repr((basis.heading_scale_m, basis.num_poses)).encode())
    return digest.hexdigest()[:16]


def _final_x(coeff: np.ndarray, basis: PcaBasis) -> np.ndarray:
    """Forward position of the last waypoint, linear in the coefficients.  (n, K) → (n,)"""
    column = 3 * (basis.num_poses - 1)  # features are (x, y, scaled heading) per pose
    return coeff @ basis.components[:, column] + basis.mean[column]


@dataclass(frozen=True)
class DriftPcaGenerator:
    basis: PcaBasis
    config: DriftPcaConfig = DriftPcaConfig()
    name: str = NAME

    def describe(self) -> dict[str, Any]:
        return {"generator": self.name, **asdict(self.config), "pca_basis": basis_fingerprint(self.basis),
                "n_components": self.basis.n_components}

    def generate(self, scene: OracleScene, alpha: float, n: int, seed: int) -> Generated:
        check_request(alpha, n)
        std = np.maximum(np.sqrt(self.basis.explained_variance), _MIN_STD)  # (K,)
        c_gt = encode(scene.expert[None], self.basis)  # (1, K)
        c_pos = encode(scene.positives, self.basis) if scene.num_positives else c_gt  # (P, K)
        rng = np.random.default_rng(seed)
        k = self.basis.n_components
        draw = rng.standard_normal((n, k)) * std  # (n, K) prior sample x_i
        d2 = (((draw[:, None, :] - c_pos[None]) / std) ** 2).mean(axis=-1)  # (n, P)
        gumbel = rng.gumbel(size=d2.shape)  # (n, P)
        anchor = np.argmax(-d2 / self.config.temperature + gumbel, axis=1)  # (n,)
        eps = rng.standard_normal((n, k))  # (n, K)
        target = (1.0 - alpha) * c_pos[anchor] + alpha * c_gt  # (n, K) the drift target A_i, in PCA space
        noise = self.config.noise(alpha) * std * eps  # (n, K)
        coeff = target + _within_span(target, noise, np.concatenate([c_pos, c_gt]), self.basis,
                                      self.config.progress_margin_m)[:, None] * noise
        poses = decode(coeff, self.basis)  # (n, 8, 3)
        anchor = anchor.astype(np.int64) if scene.num_positives else np.full(n, -1, dtype=np.int64)
        return Generated(poses, anchor, coeff)


def _within_span(target: np.ndarray, noise: np.ndarray, attractors: np.ndarray, basis: PcaBasis, margin: float) -> np.ndarray:
    """Per candidate, the largest s ∈ [0, 1] keeping x₈(target + s·noise) within the attractors' x₈ span ± margin.  → (n,)"""
    span = _final_x(attractors, basis)  # (P + 1,)
    lo, hi = span.min() - margin, span.max() + margin
    base = _final_x(target, basis)  # (n,) inside [lo, hi]: an interpolation of attractors
    push = noise @ basis.components[:, 3 * (basis.num_poses - 1)]  # (n,) the noise's share of x₈
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(push > 0, (hi - base) / push, np.where(push < 0, (lo - base) / push, np.inf))
    return np.clip(room, 0.0, 1.0)


def config_from(params: Mapping[str, Any]) -> DriftPcaConfig:
    """``[generators.drift-pca]`` of the pools configuration → its config, unknown keys refused."""
    known = set(DriftPcaConfig.__dataclass_fields__)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ConfigError(f"drift-pca: unknown parameters {unknown}; known {sorted(known)}")
    return DriftPcaConfig(**{k: float(v) for k, v in params.items()})


def _build(dataset: Dataset, params: Mapping[str, Any]) -> DriftPcaGenerator:
    return DriftPcaGenerator(load_basis(dataset), config_from(params))


def _read_scenes(dataset: Dataset, split: str, log: str, generator: DriftPcaGenerator) -> dict[str, OracleScene]:
    return {token: OracleScene(token, p.expert, p.poses) for token, p in load_positives(dataset, split, log).items()}


def _upstream(dataset: Dataset, log: str, generator: DriftPcaGenerator) -> dict[str, str]:
    return {**dataset.upstream(POSITIVES.name, log, POSITIVES.command), **dataset.upstream(PCA.name, PCA_SHARD, PCA.command)}


SPEC = GeneratorSpec(NAME, _build, _read_scenes, _upstream)
