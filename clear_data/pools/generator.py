"""Candidate generators behind one small interface, looked up by name.

A generator turns one scene's trajectory-space inputs — the expert (precision anchor) and the
geometric positive set S_geom — into ``n`` candidates for an attraction level ``alpha``,
deterministically from ``seed``. The pool job only sees this interface, so the learned CLEAR
decoder can replace ``drift-pca`` without touching the job, the tables or the labels.

A generator may need dataset resources (``drift-pca``: the ``pca_basis`` table). Its spec names
them; the pipeline reads them (I/O stays at the edge) and hands them to ``build``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from clear_data.errors import ConfigError, ShapeError

NUM_POSES = 8


@dataclass(frozen=True)
class GeneratorScene:
    """One scene as a generator sees it: expert (8, 3) and positives (P, 8, 3), P ≥ 0, ego frame."""

    scene_token: str
    expert: np.ndarray
    positives: np.ndarray

    def __post_init__(self) -> None:
        expert = np.asarray(self.expert, dtype=np.float64)
        positives = np.asarray(self.positives, dtype=np.float64).reshape(-1, NUM_POSES, 3)
        if expert.shape != (NUM_POSES, 3) or not np.isfinite(expert).all():
            raise ShapeError(f"scene {self.scene_token}: expert must be finite ({NUM_POSES}, 3), got {expert.shape}")
        if not np.isfinite(positives).all():
            raise ShapeError(f"scene {self.scene_token}: non-finite positive poses")
        object.__setattr__(self, "expert", expert)
        object.__setattr__(self, "positives", positives)

    @property
    def num_positives(self) -> int:
        return len(self.positives)


@dataclass(frozen=True)
class Generated:
    """``n`` candidates with the per-candidate features later models need.

    poses (n, 8, 3) ego rear-axle frame at t = 0.5 … 4 s; anchor (n,) int64 index of the positive
    the candidate was attracted to (-1: the expert stood in, the scene had no positive);
    latent (n, D) float64 the code the generator decoded (drift-pca: PCA coefficients).
    """

    poses: np.ndarray
    anchor: np.ndarray
    latent: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.poses)
        if self.poses.shape != (n, NUM_POSES, 3) or self.anchor.shape != (n,) or self.latent.ndim != 2 or len(self.latent) != n:
            raise ShapeError(f"generated: poses {self.poses.shape}, anchor {self.anchor.shape}, latent {self.latent.shape} disagree")
        if not np.isfinite(self.poses).all():
            raise ShapeError("generated: non-finite candidate poses")


class Generator(Protocol):
    name: str

    def generate(self, scene: GeneratorScene, alpha: float, n: int, seed: int) -> Generated: ...

    def describe(self) -> dict[str, Any]:
        """Name, parameters and a fingerprint of any fitted resource: the provenance of its output."""
        ...


@dataclass(frozen=True)
class GeneratorSpec:
    name: str
    needs: tuple[str, ...]  # dataset resources the pipeline loads for it, e.g. ("pca_basis",)
    build: Callable[[Mapping[str, Any], Mapping[str, Any]], Generator]  # (resources, params) → generator


GENERATORS: dict[str, GeneratorSpec] = {}


def register_generator(spec: GeneratorSpec) -> None:
    GENERATORS[spec.name] = spec


def generator_spec(name: str) -> GeneratorSpec:
    from clear_data.pools import drift_pca  # noqa: F401  (registers the built-in generator)

    if name not in GENERATORS:
        raise ConfigError(f"unknown generator {name!r}; registered: {sorted(GENERATORS)}")
    return GENERATORS[name]


def build_generator(name: str, resources: Mapping[str, Any], params: Mapping[str, Any] | None = None) -> Generator:
    spec = generator_spec(name)
    missing = [r for r in spec.needs if r not in resources]
    if missing:
        raise ConfigError(f"generator {name!r} needs resources {missing}")
    return spec.build(resources, dict(params or {}))


def check_request(alpha: float, n: int) -> None:
    if not 0.0 <= alpha <= 1.0:
        raise ConfigError(f"alpha must be in [0, 1], got {alpha}")
    if int(n) != n or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n}")
