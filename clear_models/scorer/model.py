"""The Cross-Attention Scorer: each candidate's F_traj (and, with ``poses``, its own waypoints) is a query
reading the scene's memory; its estimate of the candidate's pdms is one scalar head, or the NAVSIM
v1.1 formula over one head per sub-score (``target = "subscores"``). Candidates also attend to each
other (the decoder layer's self-attention), so a score is relative to the pool it is in."""

from __future__ import annotations

import torch
from torch import nn

from clear_models.nn.blocks import CrossAttentionStack
from clear_models.scorer.config import ScorerConfig

SUBSCORES = ("pdms_nc", "pdms_dac", "pdms_ep", "pdms_ttc", "pdms_comfort")  # the candidates table's label columns
POSE_SCALE = (10.0, 10.0, 1.0)  # m, m, rad: poses enter the query at about unit scale


def pdms_formula(subscores: torch.Tensor) -> torch.Tensor:
    """(..., 5) NC, DAC, EP, TTC, C in [0, 1] → (...,) NC · DAC · (5 EP + 5 TTC + 2 C) / 12 (NAVSIM v1.1)."""
    nc, dac, ep, ttc, comfort = subscores.unbind(dim=-1)
    return nc * dac * (5 * ep + 5 * ttc + 2 * comfort) / 12


class CrossAttentionScorer(nn.Module):
    def __init__(self, config: ScorerConfig, candidate_dim: int, memory_dim: int):
        super().__init__()
        self.config = config
        query_dim = candidate_dim + (8 * 3 if config.poses else 0)
        self.read = CrossAttentionStack(query_dim, memory_dim, config.dim, config.heads, config.depth)
        self.head = nn.Linear(config.dim, len(SUBSCORES) if config.target == "subscores" else 1)
        self.register_buffer("pose_scale", torch.tensor(POSE_SCALE), persistent=False)

    def logits(self, candidates: torch.Tensor, poses: torch.Tensor, memory: torch.Tensor,
               mask: torch.Tensor | None = None) -> torch.Tensor:
        """candidates (B, N, F) F_traj, poses (B, N, 8, 3), memory (B, M, D), mask (B, M) → (B, N, heads)."""
        if self.config.poses:
            candidates = torch.cat([candidates, (poses / self.pose_scale).flatten(2)], dim=-1)
        return self.head(self.read(candidates, memory, mask))

    def forward(self, candidates: torch.Tensor, poses: torch.Tensor, memory: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """→ scores (B, N): the estimated pdms of each candidate."""
        return score_of(self.logits(candidates, poses, memory, mask), self.config)


def score_of(logits: torch.Tensor, config: ScorerConfig) -> torch.Tensor:
    """(B, N, heads) → (B, N): the scalar head, or the formula over the sub-score probabilities."""
    return pdms_formula(torch.sigmoid(logits)) if config.target == "subscores" else logits[..., 0]


def rank_loss(scores: torch.Tensor, pdms: torch.Tensor, margin: float) -> torch.Tensor:
    """Eq. 6: mean over pairs with y_i − y_j > m of max(0, m − (S_i − S_j)); 0 when a batch has no such pair."""
    better = (pdms[:, :, None] - pdms[:, None, :]) > margin  # (B, N, N) pairs (i, j), i strictly better
    hinge = torch.relu(margin - (scores[:, :, None] - scores[:, None, :]))  # (B, N, N)
    pairs = better.sum()
    return (hinge * better).sum() / pairs.clamp(min=1)


def listwise_loss(scores: torch.Tensor, pdms: torch.Tensor, temperature: float) -> torch.Tensor:
    """Mean over pools of the cross-entropy from softmax(pdms / τ) to softmax(scores / τ): every candidate's
    place in its pool counts, not only pairs beyond a margin."""
    target = torch.softmax(pdms / temperature, dim=-1)  # (B, N)
    return -(target * torch.log_softmax(scores / temperature, dim=-1)).sum(dim=-1).mean()


def scorer_loss(logits: torch.Tensor, pdms: torch.Tensor, subscores: torch.Tensor | None,
                config: ScorerConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """λ_rank · L_rank + λ_mse · L_fit: Eq. 7 with target pdms; with sub-scores, L_fit is their mean BCE.

    logits (B, N, heads), pdms (B, N), subscores (B, N, 5) or None.
    """
    scores = score_of(logits, config)
    if config.ranking == "hinge":
        rank = rank_loss(scores, pdms, config.margin)
    else:
        rank = listwise_loss(scores, pdms, config.list_temperature)
    if config.target == "subscores":
        fit = nn.functional.binary_cross_entropy_with_logits(logits, subscores)
    else:
        fit = (scores - pdms).square().mean()
    loss = config.rank_weight * rank + config.mse_weight * fit
    return loss, {"rank": float(rank.detach()), "fit": float(fit.detach())}
