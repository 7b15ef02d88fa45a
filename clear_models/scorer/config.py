"""The Cross-Attention Scorer's sizes and objective (Eqs. 6–7)."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError


@dataclass(frozen=True)
class ScorerConfig:
    dim: int = 64
    heads: int = 4
    depth: int = 2
    margin: float = 0.05  # m: pairs count when y_i − y_j > m (pdms units), and the hinge's margin
    rank_weight: float = 1.0  # λ_rank
    mse_weight: float = 1.0  # λ_mse

    def __post_init__(self) -> None:
        if self.dim % self.heads or self.margin < 0 or min(self.rank_weight, self.mse_weight) < 0:
            raise ConfigError(f"scorer: dim must split into heads, margin and weights >= 0, got {self}")


PRESETS = {"tiny": ScorerConfig(dim=32, heads=2, depth=1), "small": ScorerConfig(),
           "paper": ScorerConfig(dim=256, heads=8, depth=4)}


def preset(name: str, **overrides) -> ScorerConfig:
    if name not in PRESETS:
        raise ConfigError(f"scorer: unknown preset {name!r} (have {', '.join(PRESETS)})")
    return ScorerConfig(**{**PRESETS[name].__dict__, **overrides})
