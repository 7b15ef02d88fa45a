"""Training the CLEAR decoder with the shared loop: scene batches, the drift + WTA loss, held-out figures.

Per training step and scene: α ~ U[alpha_low, alpha_high] and N noise vectors ~ N(0, I), both from
``task.generator`` (saved in checkpoints); N candidates in one forward pass; z_i = enc(τ_i) through
the frozen VAE encoder, with gradients flowing through it to the decoder; the positives' and the
expert's codes, the soft assignment and the target are computed without gradient.

Held-out evaluation (the validation logs' scenes) generates ``eval_candidates`` candidates at
each α of ``EVAL_ALPHAS`` from fixed noise and reports, per α, diversity (mean pairwise ADE
between candidates), mean ADE and min-ADE to the expert, beside constant velocity's ADE. Each
evaluation also stores the Figure 2 snapshot (a left-turn and a right-turn held-out scene, their
candidates and codes at α ∈ {0.1, 0.5, 0.9}) under ``figure2/``.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from clear_data.pools.baselines import constant_velocity
from clear_data.pools.drift_pca import basis_fingerprint
from clear_data.pools.inputs import VELOCITY_SCALE
from clear_data.pools.labels import mean_pairwise_distance
from clear_data.pools.schemes import DEFAULT_ALPHAS
from clear_data.positives.sampling import mean_waypoint_distance
from clear_data.tables import Dataset
from clear_data.trajectory.maneuvers import Maneuver
from clear_data.trajectory.pca import PcaBasis
from clear_models.data.scenes import SceneIndex, features_of, scene_batches
from clear_models.decoder.config import DecoderConfig, DriftConfig
from clear_models.decoder.drift import (
    attraction,
    drift_field,
    drift_loss,
    drift_target,
    repulsion,
    soft_assignment,
    wta_loss,
)
from clear_models.decoder.model import ClearDecoder
from clear_models.device import device_of, to_device
from clear_models.train.checkpoint import export_model
from clear_models.train.distributed import Processes
from clear_models.vae.model import TrajectoryEncoder

EVAL_ALPHAS = DEFAULT_ALPHAS  # the pools' α levels
FIGURE_ALPHAS = (0.1, 0.5, 0.9)
FIGURE_DIR = "figure2"


def pool_geometry(candidates: np.ndarray, expert: np.ndarray, positives: np.ndarray | None = None,
                  positives_mask: np.ndarray | None = None, within_m: float = 1.0) -> dict[str, float]:
    """(S, N, 8, 3) candidates, (S, 8, 3) experts → diversity (the pools' pairwise measure), mean ADE and
    min-ADE, averaged over scenes; with positives (S, P, 8, 3) and their mask (S, P), also how many distinct
    positives some candidate lies within ``within_m`` of (ADE), per scene — the spread the α = 0 end asks for."""
    to_expert = mean_waypoint_distance(candidates, expert[:, None])  # (S, N) ADE
    out = {"diversity_m": float(mean_pairwise_distance(candidates[..., :2]).mean()),
           "ade_m": float(to_expert.mean()), "min_ade_m": float(to_expert.min(axis=1).mean())}
    if positives is not None and positives.shape[1]:
        to_positives = mean_waypoint_distance(candidates[:, :, None], positives[:, None])  # (S, N, P)
        covered = ((to_positives <= within_m).any(axis=1) & positives_mask).sum(axis=1)  # (S,)
        out["positives_covered"] = float(covered.mean())
    return out


class DecoderTask:
    name = "decoder"

    def __init__(self, dataset: Dataset, index: SceneIndex, encoder_name: str, train_tokens: list[str],
                 heldout_tokens: list[str], vae: TrajectoryEncoder, basis: PcaBasis, config: DecoderConfig,
                 drift: DriftConfig, seed: int, run_dir: Path, vae_run: str, eval_candidates: int = 16,
                 is_main: bool = True):
        self.dataset, self.index, self.encoder_name = dataset, index, encoder_name
        self.train_tokens, self.heldout_tokens = train_tokens, heldout_tokens
        self.vae, self.basis, self.config, self.drift, self.seed = vae, basis, config, drift, seed
        self.run_dir, self.vae_run, self.eval_candidates, self.is_main = Path(run_dir), vae_run, eval_candidates, is_main
        self.heldout_features = features_of(dataset, encoder_name, heldout_tokens)  # (H, T, D) float16
        _, t, d = self.heldout_features.shape
        self.model = ClearDecoder(config, t, d, basis)
        self.generator = torch.Generator().manual_seed(seed)
        self.evaluations = 0
        self.figure_rows = figure_scenes(index, heldout_tokens)

    # -- the loop's protocol ------------------------------------------------------------------------
    def batches(self, processes: Processes, batch_size: int):
        return scene_batches(self.dataset, self.index, self.encoder_name, self.train_tokens, batch_size, self.seed,
                             rank=processes.rank, world_size=processes.world_size)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict[str, float]]:
        b, n = len(batch.inputs), self.drift.candidates
        low, high = self.drift.alpha_low, self.drift.alpha_high
        device = batch.inputs.features.device  # draws on the CPU generator, then moved: the same numbers anywhere
        alpha = (low + (high - low) * torch.rand(b, generator=self.generator)).to(device)  # (B,)
        noise = torch.randn(b, n, self.config.noise_dim, generator=self.generator).to(device)  # (B, N, noise_dim)
        out = model(batch.inputs, alpha, noise)
        z = self.vae.encode(out.poses)  # (B, N, Z), gradients flow through the frozen encoder
        targets = batch.targets
        with torch.no_grad():
            positives = self.vae.encode(targets.positives)  # (B, P, Z)
            expert = self.vae.encode(targets.expert)  # (B, Z)
            if self.drift.target == "field":
                target = z.detach() + drift_field(z, positives, targets.positives_mask, expert, alpha,
                                                  self.drift.field_temperature)
            else:
                weights = soft_assignment(z.detach(), positives, targets.positives_mask, self.drift.temperature)
                attract = attraction(weights, positives, expert, alpha, targets.positives_mask.any(dim=1))
                target = drift_target(z.detach(), attract, repulsion(z.detach()), self.drift.target)
        l_drift = drift_loss(z, target)
        l_wta = wta_loss(out.poses, targets.expert, alpha)
        loss = self.drift.drift_weight * l_drift + self.drift.wta_weight * l_wta
        return loss, {"drift": float(l_drift.detach()), "wta": float(l_wta.detach())}

    def evaluate(self, model) -> dict[str, float]:
        rows = self.index.rows(self.heldout_tokens)
        expert = self.index.expert[rows]
        speed = np.hypot(self.index.ego[rows, 0], self.index.ego[rows, 1]) * VELOCITY_SCALE
        metrics = {"heldout_constant_velocity_ade_m": float(mean_waypoint_distance(constant_velocity(speed), expert).mean())}
        for alpha in EVAL_ALPHAS:
            poses, _ = self.generate(model, rows, self.heldout_features, alpha, self.eval_candidates)
            for name, value in pool_geometry(poses, expert, self.index.positives[rows],
                                             self.index.positives_mask[rows]).items():
                metrics[f"heldout_a{alpha:g}_{name}"] = value
        self.evaluations += 1
        if self.is_main:
            self.snapshot(model)
        return metrics

    def to(self, device) -> None:
        """The frozen VAE encoder goes where the decoder goes (the loop calls this)."""
        self.vae.to(device)

    def state_dict(self) -> dict:
        return {"evaluations": self.evaluations}

    def load_state_dict(self, state: dict) -> None:
        self.evaluations = int(state.get("evaluations", 0))

    def export(self, run_dir: Path) -> None:
        _, t, d = self.heldout_features.shape
        export_model(run_dir, self.model, {
            "model": "decoder", "config": asdict(self.config), "drift": asdict(self.drift),
            "features": {"encoder": self.encoder_name, "tokens": t, "dim": d},
            "pca_basis": basis_fingerprint(self.basis), "vae_run": self.vae_run})

    # -- generation and figures -----------------------------------------------------------------------
    def generate(self, model, rows: np.ndarray, features: np.ndarray, alpha: float, n: int,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Candidates (S, n, 8, 3) and their codes (S, n, Z) of the given scenes, from noise fixed by ``seed``."""
        g = torch.Generator().manual_seed(seed)
        poses, codes = [], []
        was_training = model.training
        model.eval()
        device = device_of(model)
        with torch.no_grad():
            for start in range(0, len(rows), 64):
                part = rows[start:start + 64]
                inputs = to_device(self.index.inputs(part, features[start:start + 64]), device)
                noise = torch.randn(len(part), n, self.config.noise_dim, generator=g).to(device)
                out = model(inputs, torch.full((len(part),), float(alpha), device=device), noise)
                poses.append(out.poses.float().cpu().numpy())
                codes.append(self.vae.encode(out.poses).float().cpu().numpy())
        model.train(was_training)
        return np.concatenate(poses), np.concatenate(codes)

    def snapshot(self, model) -> Path | None:
        """Figure 2's data at this evaluation: figure2/eval_<k>.npz (candidates, codes, experts, α)."""
        if not len(self.figure_rows):
            return None
        rows = self.index.rows([self.heldout_tokens[i] for i in self.figure_rows])
        features = self.heldout_features[self.figure_rows]
        out = [self.generate(model, rows, features, a, 32, seed=1) for a in FIGURE_ALPHAS]
        folder = self.run_dir / FIGURE_DIR
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"eval_{self.evaluations:03d}.npz"
        with torch.no_grad():
            expert = torch.from_numpy(self.index.expert[rows]).to(device_of(model))
            expert_codes = self.vae.encode(expert).float().cpu().numpy()
        np.savez(path, poses=np.stack([p for p, _ in out]), codes=np.stack([c for _, c in out]),
                 expert=self.index.expert[rows], expert_codes=expert_codes, alphas=np.array(FIGURE_ALPHAS),
                 maneuver=self.index.maneuver[rows], evaluation=self.evaluations)
        return path


def figure_scenes(index: SceneIndex, tokens: list[str]) -> np.ndarray:
    """Positions in ``tokens`` of the first held-out left-turn and right-turn scene (those that exist)."""
    maneuver = index.maneuver[index.rows(tokens)]
    picks = [np.flatnonzero(maneuver == m)[:1] for m in (Maneuver.LEFT_TURN, Maneuver.RIGHT_TURN)]
    return np.concatenate(picks).astype(np.int64)
