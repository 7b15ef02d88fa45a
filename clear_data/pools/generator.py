"""Candidate generators behind one small interface.

A generator turns one scene's inputs into ``n`` candidates for an attraction level ``alpha``,
deterministically from ``seed``. What a scene's inputs are is the generator's business, and its
type says so: ``drift-pca`` reads an :class:`OracleScene` (the expert future and the positive set,
which a planner does not have); the CLEAR decoder reads only what the car sees. The pool job only
sees this interface, so the learned decoder replaces ``drift-pca`` without touching the job, the
tables or the labels.

A :class:`GeneratorSpec` is the adapter between a generator and a dataset: it builds the
generator from the dataset's resources (PCA basis, checkpoint), reads a log's scene inputs, and
names the shards those come from (so pools are redone when they change). The job keeps an
explicit registry of specs (``pipelines/pools.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import numpy as np

from clear_data.errors import ConfigError, ShapeError
from clear_data.tables import Dataset

NUM_POSES = 8


@dataclass(frozen=True)
class OracleScene:
    """One scene as ``drift-pca`` sees it: expert (8, 3) and positives (P, 8, 3), P ≥ 0, ego frame."""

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

    def generate(self, scene: Any, alpha: float, n: int, seed: int) -> Generated: ...

    def describe(self) -> dict[str, Any]:
        """Name, parameters and a fingerprint of any fitted resource: the provenance of its output."""
        ...


@dataclass(frozen=True)
class GeneratorSpec:
    name: str
    build: Callable[[Dataset, Mapping[str, Any]], Generator]  # (dataset, params) → generator, resources read
    read_scenes: Callable[[Dataset, str, str, Generator], Mapping[str, Any]]  # (dataset, split, log, built) → token → input
    upstream: Callable[[Dataset, str, Generator], dict[str, str]]  # (dataset, log, built) → digests a log's pools depend on


def generator_checkpoint(generator: Generator) -> str:
    """What candidate rows record as the generator's fitted resource: ``describe()["checkpoint"]`` when the
    generator names one (clear-decoder: its weights' sha256), else a digest of ``describe()``."""
    from clear_data.tables import digest_json

    described = generator.describe()
    return str(described.get("checkpoint") or digest_json(described)[:16])


def check_request(alpha: float, n: int) -> None:
    if not 0.0 <= alpha <= 1.0:
        raise ConfigError(f"alpha must be in [0, 1], got {alpha}")
    if int(n) != n or n < 1:
        raise ConfigError(f"n must be a positive integer, got {n}")
