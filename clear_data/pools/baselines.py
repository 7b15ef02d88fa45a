"""The planner-visible baselines the CLEAR decoder is measured against, as pool generators.

* ``constant-velocity``: NAVSIM's ConstantVelocityAgent — straight ahead at the current speed,
  heading 0; every candidate is the same trajectory (the pool of a planner with one answer).
* ``vocabulary``: N entries of the dataset's vocabulary drawn for the scene's navigation command
  (left: final lateral offset > +lateral_m, right: < −lateral_m, straight: within ±lateral_m,
  unknown: any), weighted by how well each entry's initial speed matches the ego's,
  w ∝ exp(−½ (Δv / speed_sigma)²), without replacement while entries last. What a command-
  conditioned vocabulary planner without a scorer proposes.

Both read a :class:`~clear_data.pools.inputs.PlannerScene` without features, so they run on any
ingested dataset and cannot see the future. Candidates carry anchor −1; latent is the poses flattened.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

from clear_data.errors import ConfigError
from clear_data.pools.generator import NUM_POSES, Generated, GeneratorSpec, check_request
from clear_data.pools.inputs import PlannerScene, read_planner_scenes
from clear_data.positives.records import VocabularyEntries
from clear_data.tables import Dataset, digest_json
from clear_data.trajectory.tables import VOCABULARY, choose_vocabulary_size, read_vocabulary, vocabulary_shard

STEP_S = 0.5  # NAVSIM's 2 Hz future


def _generated(poses: np.ndarray) -> Generated:
    n = len(poses)
    return Generated(poses, np.full(n, -1, np.int64), poses.reshape(n, -1).astype(np.float64))


def constant_velocity(speed: np.ndarray) -> np.ndarray:
    """(S,) current speeds (m/s) → (S, 8, 3) straight ahead at that speed, heading 0."""
    poses = np.zeros((len(speed), NUM_POSES, 3))
    poses[..., 0] = np.asarray(speed, np.float64)[:, None] * STEP_S * np.arange(1, NUM_POSES + 1)
    return poses


@dataclass(frozen=True)
class ConstantVelocityGenerator:
    name: str = "constant-velocity"

    def describe(self) -> dict[str, Any]:
        return {"generator": self.name}

    def generate(self, scene: PlannerScene, alpha: float, n: int, seed: int) -> Generated:
        check_request(alpha, n)
        return _generated(np.repeat(constant_velocity(np.array([scene.speed])), n, axis=0))


@dataclass(frozen=True)
class CommandVocabularyConfig:
    size: int | None = None  # vocabulary K; None = the largest present
    lateral_m: float = 2.0  # final lateral offset that separates left / straight / right
    speed_sigma: float = 2.0  # m/s: the initial-speed match's width

    def __post_init__(self) -> None:
        if self.lateral_m < 0 or self.speed_sigma <= 0:
            raise ConfigError(f"vocabulary generator: need lateral_m >= 0 and speed_sigma > 0, got {self}")


@dataclass(frozen=True)
class CommandVocabularyGenerator:
    vocabulary: VocabularyEntries
    config: CommandVocabularyConfig
    fingerprint: str
    name: str = "vocabulary"

    def describe(self) -> dict[str, Any]:
        return {"generator": self.name, **asdict(self.config), "vocabulary": self.fingerprint,
                "size": len(self.vocabulary.entry_id)}

    def entries_for(self, command: str) -> np.ndarray:
        """Rows of the vocabulary that follow ``command`` (all rows when none or the command is unknown)."""
        y = self.vocabulary.poses[:, -1, 1]
        lat = self.config.lateral_m
        keep = {"left": y > lat, "right": y < -lat, "straight": np.abs(y) <= lat}.get(command, np.ones(len(y), bool))
        rows = np.flatnonzero(keep)
        return rows if len(rows) else np.arange(len(y))

    def generate(self, scene: PlannerScene, alpha: float, n: int, seed: int) -> Generated:
        check_request(alpha, n)
        rows = self.entries_for(scene.command_name)
        speed0 = np.linalg.norm(self.vocabulary.poses[rows, 0, :2], axis=-1) / STEP_S  # (R,)
        weight = np.exp(-0.5 * ((speed0 - scene.speed) / self.config.speed_sigma) ** 2) + 1e-12
        rng = np.random.default_rng(seed)
        picked = rng.choice(rows, size=n, replace=n > len(rows), p=weight / weight.sum())
        return _generated(self.vocabulary.poses[picked].astype(np.float64))


def _no_features(dataset: Dataset, split: str, log: str, generator) -> dict[str, PlannerScene]:
    return read_planner_scenes(dataset, split, log)


def _nothing_more(dataset: Dataset, log: str, generator) -> dict[str, str]:
    return {}  # the job records the ingest shard already; the vocabulary's digest is in describe() → the settings


def _build_vocabulary(dataset: Dataset, params: Mapping[str, Any]) -> CommandVocabularyGenerator:
    known = set(CommandVocabularyConfig.__dataclass_fields__)
    if set(params) - known:
        raise ConfigError(f"vocabulary generator: unknown parameters {sorted(set(params) - known)}; known {sorted(known)}")
    config = CommandVocabularyConfig(**params)
    size = choose_vocabulary_size(dataset, config.size)
    vocabulary = read_vocabulary(dataset, size)
    fingerprint = digest_json(dataset.upstream(VOCABULARY.name, vocabulary_shard(size), VOCABULARY.command))[:16]
    return CommandVocabularyGenerator(vocabulary, CommandVocabularyConfig(size, config.lateral_m, config.speed_sigma),
                                      fingerprint)


CONSTANT_VELOCITY = GeneratorSpec("constant-velocity", lambda dataset, params: ConstantVelocityGenerator(), _no_features,
                                  _nothing_more)
COMMAND_VOCABULARY = GeneratorSpec("vocabulary", _build_vocabulary, _no_features, _nothing_more)
