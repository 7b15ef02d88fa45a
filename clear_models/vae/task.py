"""Training the VAE with the shared loop: batches of trajectories, the loss, held-out figures, the export."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_models.device import device_of
from clear_models.train.batches import ArrayBatches
from clear_models.train.checkpoint import export_model
from clear_models.train.distributed import Processes
from clear_models.vae.config import VaeConfig
from clear_models.vae.data import TrajectoryCorpus
from clear_models.vae.loss import position_error, vae_loss
from clear_models.vae.model import TrajectoryVae


class VaeTask:
    name = "vae"

    def __init__(self, corpus: TrajectoryCorpus, config: VaeConfig, seed: int):
        self.corpus, self.config, self.seed = corpus, config, seed
        self.model = TrajectoryVae(config)
        self.generator = None  # the reparameterisation noise comes with the batches

    def _noise(self, epoch: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng([self.seed, epoch, 1])
        return {"noise": rng.standard_normal((len(self.corpus.train), self.config.latent_dim), dtype=np.float32)}

    def batches(self, processes: Processes, batch_size: int) -> ArrayBatches:
        train = self.corpus.train
        return ArrayBatches({"poses": train.poses, "maneuver": train.maneuver}, batch_size, self.seed,
                            processes.rank, processes.world_size, epoch_arrays=self._noise)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict[str, float]]:
        recon, logits, mu, logvar = model(batch["poses"], batch["noise"])
        return vae_loss(recon, logits, mu, logvar, batch["poses"], batch["maneuver"], self.config)

    def predict(self, model: TrajectoryVae, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Posterior-mean reconstruction error (m), predicted maneuver and code of each trajectory (eval mode)."""
        errors, predicted, codes = [], [], []
        was_training = model.training
        model.eval()
        device = device_of(model)
        with torch.no_grad():
            for start in range(0, len(poses), 4096):
                x = torch.from_numpy(poses[start:start + 4096]).to(device)
                recon, logits, mu, _ = model(x)
                errors.append(position_error(recon.float(), x).cpu().numpy())
                predicted.append(logits.argmax(-1).cpu().numpy())
                codes.append(mu.float().cpu().numpy())
        model.train(was_training)
        return np.concatenate(errors), np.concatenate(predicted), np.concatenate(codes)

    def evaluate(self, model) -> dict[str, float]:
        held = self.corpus.heldout
        errors, predicted, _ = self.predict(model, held.poses)
        majority = np.bincount(self.corpus.train.maneuver, minlength=len(MANEUVER_NAMES)).argmax()
        return {"heldout_reconstruction_m": float(errors.mean()),
                "heldout_reconstruction_p95_m": float(np.quantile(errors, 0.95)),
                "heldout_maneuver_accuracy": float((predicted == held.maneuver).mean()),
                "heldout_majority_accuracy": float((held.maneuver == majority).mean())}

    def export(self, run_dir: Path) -> None:
        config = {"model": "vae", "config": asdict(self.config)}
        export_model(run_dir, self.model, config)
        export_model(run_dir, self.model.encoder, {**config, "model": "vae_encoder"}, name="encoder")

