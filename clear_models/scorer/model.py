"""The Cross-Attention Scorer: each candidate's F_traj is a query reading the scene's memory; one scalar
each, the estimate of its pdms. Candidates also attend to each other (the decoder layer's self-attention),
so a score is relative to the pool it is in."""

from __future__ import annotations

import torch
from torch import nn

from clear_models.nn.blocks import CrossAttentionStack
from clear_models.scorer.config import ScorerConfig


class CrossAttentionScorer(nn.Module):
    def __init__(self, config: ScorerConfig, candidate_dim: int, memory_dim: int):
        super().__init__()
        self.config = config
        self.read = CrossAttentionStack(candidate_dim, memory_dim, config.dim, config.heads, config.depth)
        self.head = nn.Linear(config.dim, 1)

    def forward(self, candidates: torch.Tensor, memory: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """candidates (B, N, F) F_traj, memory (B, M, D), mask (B, M) → scores (B, N)."""
        return self.head(self.read(candidates, memory, mask))[..., 0]


def rank_loss(scores: torch.Tensor, pdms: torch.Tensor, margin: float) -> torch.Tensor:
    """Eq. 6: mean over pairs with y_i − y_j > m of max(0, m − (S_i − S_j)); 0 when a batch has no such pair."""
    better = (pdms[:, :, None] - pdms[:, None, :]) > margin  # (B, N, N) pairs (i, j), i strictly better
    hinge = torch.relu(margin - (scores[:, :, None] - scores[:, None, :]))  # (B, N, N)
    pairs = better.sum()
    return (hinge * better).sum() / pairs.clamp(min=1)


def scorer_loss(scores: torch.Tensor, pdms: torch.Tensor, config: ScorerConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """λ_rank · L_rank + λ_mse · L_mse (Eq. 7)."""
    rank = rank_loss(scores, pdms, config.margin)
    mse = (scores - pdms).square().mean()
    loss = config.rank_weight * rank + config.mse_weight * mse
    return loss, {"rank": float(rank.detach()), "mse": float(mse.detach())}
