"""The Adaptive Scheduler: K scheme logits (Eq. 4) and, optionally, K scheme values from H_LLM."""

from __future__ import annotations

import torch
from torch import nn

from clear_models.nn.blocks import CrossAttentionStack
from clear_models.scheduler.config import SchedulerConfig


class AdaptiveScheduler(nn.Module):
    def __init__(self, config: SchedulerConfig, memory_dim: int, schemes: int):
        super().__init__()
        self.config, self.schemes = config, schemes
        self.queries = nn.Parameter(torch.zeros(1, config.queries, config.dim))
        nn.init.trunc_normal_(self.queries, std=0.02)
        self.read = CrossAttentionStack(config.dim, memory_dim, config.dim, config.heads, config.depth)
        self.logits = nn.Linear(config.dim, schemes)
        self.values = nn.Linear(config.dim, schemes)

    def forward(self, memory: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """memory (B, M, D) H_LLM tokens, mask (B, M) → logits (B, K), predicted scheme values (B, K)."""
        pooled = self.read(self.queries.expand(len(memory), -1, -1), memory, mask).mean(dim=1)  # (B, dim)
        return self.logits(pooled), self.values(pooled)

    def choose(self, memory: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) scheme ids: argmax of the logits (the paper) or of the predicted values (``decision``)."""
        logits, values = self(memory, mask)
        return (values if self.config.decision == "values" else logits).argmax(dim=-1)


def scheduler_loss(logits: torch.Tensor, values_pred: torch.Tensor, k_opt: torch.Tensor, values: torch.Tensor,
                   config: SchedulerConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 5 (hard: CE on k_opt) or CE on softmax(values / T) (soft), + value_weight · MSE(values)."""
    if config.target == "hard":
        ce = nn.functional.cross_entropy(logits, k_opt)
    else:
        target = torch.softmax(values / config.temperature, dim=-1)  # (B, K)
        ce = -(target * torch.log_softmax(logits, dim=-1)).sum(dim=-1).mean()
    mse = (values_pred - values).square().mean()
    loss = ce + config.value_weight * mse
    return loss, {"ce": float(ce.detach()), "value_mse": float(mse.detach())}
