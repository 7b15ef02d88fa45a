"""The Adaptive Scheduler's sizes and objective."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError

TARGETS = ("hard", "soft")  # Eq. 5's cross-entropy on k_opt | on softmax(scheme values / temperature)
DECISIONS = ("logits", "values")  # argmax of the logits (the paper) | of the regressed scheme values


@dataclass(frozen=True)
class SchedulerConfig:
    dim: int = 64
    queries: int = 4
    heads: int = 4
    depth: int = 2
    target: str = "hard"
    temperature: float = 0.02  # soft targets: pdms units; 0.02 ≈ one scheme 2 points better gets e times the mass
    value_weight: float = 0.0  # weight of the regression head's MSE on the per-scheme values (0 = off)
    decision: str = "logits"

    def __post_init__(self) -> None:
        if self.target not in TARGETS or self.decision not in DECISIONS:
            raise ConfigError(f"scheduler: target must be one of {TARGETS} and decision one of {DECISIONS}, got {self}")
        if self.dim % self.heads or self.temperature <= 0 or self.value_weight < 0:
            raise ConfigError(f"scheduler: dim must split into heads, temperature > 0, value_weight >= 0, got {self}")
        if self.decision == "values" and self.value_weight == 0:
            raise ConfigError("scheduler: decision = 'values' needs value_weight > 0 (the value head must be trained)")


PRESETS = {"tiny": SchedulerConfig(dim=32, queries=2, heads=2, depth=1), "small": SchedulerConfig(),
           "paper": SchedulerConfig(dim=256, queries=8, heads=8, depth=4)}


def preset(name: str, **overrides) -> SchedulerConfig:
    if name not in PRESETS:
        raise ConfigError(f"scheduler: unknown preset {name!r} (have {', '.join(PRESETS)})")
    return SchedulerConfig(**{**PRESETS[name].__dict__, **overrides})
