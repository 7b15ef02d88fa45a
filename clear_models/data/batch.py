"""Typed batch records: what a planner may see, kept apart from what only training may see.

:class:`PlannerInputs` is everything the car has at t = 0 — scene features, ego state and history,
the navigation command. A generator (the CLEAR decoder in the pool job, the planner) takes this
type and nothing else, so it cannot read the expert future by construction. :class:`DriftTargets`
holds the expert and the positives the training losses need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from clear_data.pools.inputs import PlannerScene


@dataclass
class PlannerInputs:
    """What the car sees of B scenes."""

    features: torch.Tensor  # (B, T, D) scene feature tokens (the features table), float32
    ego: torch.Tensor  # (B, EGO_DIM) clear_data.pools.inputs.ego_vector
    command: torch.Tensor  # (B, 4) NAVSIM driving command, one-hot (left, straight, right, unknown)

    def __len__(self) -> int:
        return len(self.features)

    def to(self, device) -> "PlannerInputs":
        return PlannerInputs(self.features.to(device), self.ego.to(device), self.command.to(device))

    @classmethod
    def of(cls, scenes: list[PlannerScene]) -> "PlannerInputs":
        """Stack planner-visible scenes (each with features) into one batch."""
        return cls(torch.from_numpy(np.stack([s.features for s in scenes]).astype(np.float32)),
                   torch.from_numpy(np.stack([s.ego for s in scenes])), torch.from_numpy(np.stack([s.command for s in scenes])))


@dataclass
class DriftTargets:
    """What the drift and WTA losses compare candidates with (never given to a generator)."""

    expert: torch.Tensor  # (B, 8, 3) expert future, ego frame
    positives: torch.Tensor  # (B, P, 8, 3) S_geom, zero-padded
    positives_mask: torch.Tensor  # (B, P) bool, True = a real positive

    def to(self, device) -> "DriftTargets":
        return DriftTargets(self.expert.to(device), self.positives.to(device), self.positives_mask.to(device))


@dataclass
class SceneBatch:
    tokens: list[str]
    inputs: PlannerInputs
    targets: DriftTargets | None = None
    maneuver: torch.Tensor | None = None  # (B,) int64 expert maneuver codes (for per-class reports)
    position: np.ndarray | None = field(default=None, repr=False)  # stream position of the rows (resume)
