"""Training the Cross-Attention Scorer with the shared loop: one (scene, scheme) pool per example.

Held-out figures over the held-out scenes' pools (every α of the grid, one N): Spearman between
scores and pdms per pool (mean), the pdms of the top-ranked candidate against the best in the pool
(the oracle) and a random choice (the pool's mean pdms, its expectation).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from clear_models.data.memory import SceneMemory
from clear_models.device import device_of
from clear_models.metrics import auc, spearman
from clear_models.scorer.config import ScorerConfig
from clear_models.scorer.data import ScorerPools
from clear_models.scorer.model import SUBSCORES, CrossAttentionScorer, scorer_loss
from clear_models.train.batches import ArrayBatches
from clear_models.train.checkpoint import export_model
from clear_models.train.distributed import Processes


def ranking_figures(scores: np.ndarray, pdms: np.ndarray, prefix: str) -> dict[str, float]:
    """(E, N) scores and labels → mean per-pool Spearman, top-1 pdms, oracle and random pdms."""
    rows = np.arange(len(scores))
    rho = np.array([spearman(s, y) for s, y in zip(scores, pdms)])
    return {f"{prefix}_spearman": float(np.nanmean(rho)) if np.isfinite(rho).any() else float("nan"),
            f"{prefix}_top1_pdms": float(pdms[rows, scores.argmax(axis=1)].mean()),
            f"{prefix}_oracle_pdms": float(pdms.max(axis=1).mean()),
            f"{prefix}_random_pdms": float(pdms.mean())}


class ScorerTask:
    name = "scorer"

    def __init__(self, pools: ScorerPools, memory: SceneMemory, held_pools: ScorerPools, held_memory: SceneMemory,
                 config: ScorerConfig, seed: int):
        self.pools, self.memory, self.held_pools, self.held_memory = pools, memory, held_pools, held_memory
        self.config, self.seed = config, seed
        self.model = CrossAttentionScorer(config, pools.features.shape[-1], memory.states.shape[-1])
        self.generator = None

    @staticmethod
    def _rows(pools: ScorerPools, memory: SceneMemory) -> np.ndarray:
        index = {t: i for i, t in enumerate(memory.tokens)}
        return np.array([index[t] for t in pools.tokens], dtype=np.int64)

    def batches(self, processes: Processes, batch_size: int) -> ArrayBatches:
        rows = self._rows(self.pools, self.memory)
        return ArrayBatches({"candidates": self.pools.features, "poses": self.pools.poses, "pdms": self.pools.pdms,
                             "subscores": self.pools.subscores, "memory": self.memory.states[rows],
                             "mask": self.memory.mask[rows]}, batch_size, self.seed, processes.rank, processes.world_size)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict[str, float]]:
        logits = model.logits(batch["candidates"].float(), batch["poses"], batch["memory"].float(), batch["mask"])
        return scorer_loss(logits, batch["pdms"], batch["subscores"], self.config)

    def score(self, model, pools: ScorerPools, memory: SceneMemory, subscores: bool = False) -> np.ndarray:
        """(E, N) scores of ``pools`` (eval mode, no gradients); ``subscores``: (E, N, 5) the heads' probabilities."""
        rows = self._rows(pools, memory)
        was = model.training
        model.eval()
        out = []
        device = device_of(model)
        with torch.no_grad():
            for i in range(0, len(rows), 64):
                part = rows[i:i + 64]
                args = (torch.from_numpy(pools.features[i:i + 64]).to(device).float(),
                        torch.from_numpy(pools.poses[i:i + 64]).to(device),
                        torch.from_numpy(memory.states[part]).to(device).float(), torch.from_numpy(memory.mask[part]).to(device))
                out.append((torch.sigmoid(model.logits(*args)) if subscores else model(*args)).float().cpu())
        model.train(was)
        return torch.cat(out).numpy()

    def evaluate(self, model) -> dict[str, float]:
        scores = self.score(model, self.held_pools, self.held_memory)
        out = ranking_figures(scores, self.held_pools.pdms, "heldout")
        if self.config.target == "subscores":  # how well each head tells a failing candidate (label < 1) from the rest
            probs = self.score(model, self.held_pools, self.held_memory, subscores=True)
            for k, name in enumerate(SUBSCORES):
                out[f"heldout_{name}_auc"] = auc(self.held_pools.subscores[..., k] >= 1, probs[..., k])
        return out

    def export(self, run_dir: Path) -> None:
        export_model(run_dir, self.model, {
            "model": "scorer", "config": asdict(self.config), "memory": self.memory.source,
            "memory_dim": int(self.memory.states.shape[-1]), "candidate_dim": int(self.pools.features.shape[-1])})
