"""Training the Adaptive Scheduler with the shared loop: H_LLM → scheme, against k_opt of the pools.

Held-out scenes (token hash) give the figures a reader needs: top-1 accuracy on k_opt, and what the
chosen scheme actually achieves — its value (the best pdms in that scheme's pool) — against the
oracle k_opt, the majority class, the best fixed scheme of the training split and the paper's fixed
(α = 0.5, N = 64); plus the mean N chosen (the compute spent).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from clear_data.errors import NoDataError
from clear_models.data.memory import SceneMemory
from clear_models.device import device_of
from clear_models.scheduler.config import SchedulerConfig
from clear_models.scheduler.data import SchemeLabels
from clear_models.scheduler.model import AdaptiveScheduler, scheduler_loss
from clear_models.train.batches import ArrayBatches
from clear_models.train.checkpoint import export_model
from clear_models.train.distributed import Processes

PAPER_FIXED = (0.5, 64)


def choice_figures(chosen: np.ndarray, labels: SchemeLabels, train: SchemeLabels) -> dict[str, float]:
    """Accuracy and achieved value of ``chosen`` (S,) scheme ids on ``labels``, beside the baselines."""
    rows = np.arange(len(chosen))
    majority = int(np.bincount(train.k_opt, minlength=len(train.alphas)).argmax())
    fixed = int(train.values.mean(axis=0).argmax())
    out = {"heldout_accuracy": float((chosen == labels.k_opt).mean()),
           "heldout_majority_accuracy": float((labels.k_opt == majority).mean()),
           "heldout_value": float(labels.values[rows, chosen].mean()),
           "heldout_oracle_value": float(labels.values[rows, labels.k_opt].mean()),
           "heldout_majority_value": float(labels.values[:, majority].mean()),
           "heldout_best_fixed_value": float(labels.values[:, fixed].mean()),
           "heldout_mean_n": float(labels.sizes[chosen].mean()),
           "heldout_oracle_mean_n": float(labels.sizes[labels.k_opt].mean())}
    try:
        out["heldout_paper_fixed_value"] = float(labels.values[:, labels.scheme(*PAPER_FIXED)].mean())
    except NoDataError:  # a grid without the paper's fixed scheme
        pass
    return out


class SchedulerTask:
    name = "scheduler"

    def __init__(self, train: tuple[SceneMemory, SchemeLabels], heldout: tuple[SceneMemory, SchemeLabels],
                 config: SchedulerConfig, seed: int):
        (self.memory, self.labels), (self.held_memory, self.held_labels) = train, heldout
        self.config, self.seed = config, seed
        self.model = AdaptiveScheduler(config, self.memory.states.shape[-1], len(self.labels.alphas))
        self.generator = None

    def batches(self, processes: Processes, batch_size: int) -> ArrayBatches:
        return ArrayBatches({"memory": self.memory.states, "mask": self.memory.mask, "k_opt": self.labels.k_opt,
                             "values": self.labels.values}, batch_size, self.seed, processes.rank, processes.world_size)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict[str, float]]:
        logits, values = model(batch["memory"].float(), batch["mask"])
        return scheduler_loss(logits, values, batch["k_opt"], batch["values"], self.config)

    def choose(self, model, memory: SceneMemory) -> np.ndarray:
        was = model.training
        model.eval()
        device = device_of(model)
        with torch.no_grad():
            out = [model.choose(torch.from_numpy(memory.states[i:i + 256]).to(device).float(),
                                torch.from_numpy(memory.mask[i:i + 256]).to(device))
                   for i in range(0, len(memory.tokens), 256)]
        model.train(was)
        return torch.cat(out).cpu().numpy()

    def evaluate(self, model) -> dict[str, float]:
        return choice_figures(self.choose(model, self.held_memory), self.held_labels, self.labels)

    def export(self, run_dir: Path) -> None:
        export_model(run_dir, self.model, {
            "model": "scheduler", "config": asdict(self.config), "memory": self.memory.source,
            "memory_dim": int(self.memory.states.shape[-1]), "label_metric": self.labels.metric,
            "schemes": {"alpha": self.labels.alphas.tolist(), "n": self.labels.sizes.tolist()}})

