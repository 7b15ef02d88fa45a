"""The Cross-Attention Scorer's sizes and objective.

The paper's recipe (Eqs. 6–7: one scalar head on F_traj, hinge ranking + MSE) is
``target = "pdms"``, ``ranking = "hinge"``, ``poses = False``. The other options are the field's:
one head per PDM sub-score combined by the metric's own formula (Hydra-MDP, GTRS) — the labels
are in every pool row, and the product makes a DAC or NC failure a zero, which one scalar head has
to learn from a small within-pool spread — a listwise ranking loss over the pool, and the
candidate's own poses in its query.
"""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError

TARGETS = ("pdms", "subscores")
RANKINGS = ("hinge", "listwise")


@dataclass(frozen=True)
class ScorerConfig:
    dim: int = 64
    heads: int = 4
    depth: int = 2
    target: str = "pdms"  # pdms: one head regresses the score | subscores: a head per sub-score, combined (TARGETS)
    ranking: str = "hinge"  # hinge: Eq. 6 | listwise: cross-entropy of softmax(scores / τ) to softmax(pdms / τ)
    poses: bool = False  # the candidate's own poses join F_traj in its query
    margin: float = 0.05  # m: pairs count when y_i − y_j > m (pdms units), and the hinge's margin
    list_temperature: float = 0.05  # τ of the listwise loss, pdms units (a pool's pdms spread is a few hundredths)
    rank_weight: float = 1.0  # λ_rank
    mse_weight: float = 1.0  # λ_mse: the MSE of the score, or the BCE of the sub-scores

    def __post_init__(self) -> None:
        if self.dim % self.heads or self.margin < 0 or min(self.rank_weight, self.mse_weight) < 0:
            raise ConfigError(f"scorer: dim must split into heads, margin and weights >= 0, got {self}")
        if self.target not in TARGETS or self.ranking not in RANKINGS or self.list_temperature <= 0:
            raise ConfigError(f"scorer: target one of {TARGETS}, ranking one of {RANKINGS}, list_temperature > 0; "
                              f"got {self.target!r}, {self.ranking!r}, {self.list_temperature}")


PRESETS = {"tiny": ScorerConfig(dim=32, heads=2, depth=1), "small": ScorerConfig(),
           "paper": ScorerConfig(dim=256, heads=8, depth=4)}


def preset(name: str, **overrides) -> ScorerConfig:
    if name not in PRESETS:
        raise ConfigError(f"scorer: unknown preset {name!r} (have {', '.join(PRESETS)})")
    return ScorerConfig(**{**PRESETS[name].__dict__, **overrides})
