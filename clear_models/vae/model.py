"""Trajectory VAE: 8 × (x, y, heading) + speed profile → latent z → trajectory, plus a maneuver head on z.

Only :class:`TrajectoryEncoder` is used after pre-training: the drift loss encodes candidates and
attractors with its posterior mean, frozen. It is exported on its own (``encoder.safetensors``).
"""

from __future__ import annotations

import torch
from torch import nn

from clear_models.vae.config import VaeConfig


def trajectory_features(poses: torch.Tensor, config: VaeConfig) -> torch.Tensor:
    """(B, T, 3) poses (ego frame, t = 0.5 … 4 s) → (B, 4T): x, y scaled, heading unwrapped, speed profile."""
    step = torch.diff(poses[..., 2], dim=-1, prepend=torch.zeros_like(poses[..., :1, 2]))  # (B, T)
    heading = torch.cumsum(torch.atan2(torch.sin(step), torch.cos(step)), dim=-1)  # (B, T) unwrapped
    xy = poses[..., :2]
    moves = torch.diff(xy, dim=-2, prepend=torch.zeros_like(xy[..., :1, :]))  # (B, T, 2), from the origin
    speed = torch.linalg.vector_norm(moves, dim=-1) / 0.5  # (B, T) m/s
    feats = torch.cat([xy / config.position_scale_m, heading[..., None], (speed / config.speed_scale_mps)[..., None]], -1)
    return feats.reshape(len(poses), -1)  # (B, 4T)


def _mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-2], dims[1:-1]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers, nn.Linear(dims[-2], dims[-1]))


class TrajectoryEncoder(nn.Module):
    """(B, T, 3) → posterior mean and log-variance, each (B, latent)."""

    def __init__(self, config: VaeConfig):
        super().__init__()
        self.config = config
        self.net = _mlp([config.input_dim] + [config.hidden] * config.layers + [2 * config.latent_dim])

    def forward(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.net(trajectory_features(poses, self.config)).chunk(2, dim=-1)
        return mu, logvar.clamp(-12.0, 8.0)

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """The code the drift uses: the posterior mean.  (..., T, 3) → (..., latent)"""
        lead = poses.shape[:-2]
        return self(poses.reshape(-1, *poses.shape[-2:]))[0].reshape(*lead, self.config.latent_dim)


class TrajectoryVae(nn.Module):
    def __init__(self, config: VaeConfig):
        super().__init__()
        self.config = config
        self.encoder = TrajectoryEncoder(config)
        self.decoder = _mlp([config.latent_dim] + [config.hidden] * config.layers + [3 * config.num_poses])
        self.maneuver_head = _mlp([config.latent_dim, config.hidden, config.num_maneuvers])

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) → (B, T, 3) poses (heading unwrapped; the metres and radians of the input)."""
        out = self.decoder(z).reshape(len(z), self.config.num_poses, 3)
        return torch.cat([out[..., :2] * self.config.position_scale_m, out[..., 2:]], dim=-1)

    def forward(self, poses: torch.Tensor, noise: torch.Tensor | None = None):
        """→ reconstruction (B, T, 3), maneuver logits (B, M), mu, logvar (B, latent). In training mode z is
        sampled with ``noise`` (B, latent) standard normal; in eval mode z = mu."""
        mu, logvar = self.encoder(poses)
        z = mu + torch.exp(0.5 * logvar) * noise if self.training and noise is not None else mu
        return self.decode(z), self.maneuver_head(mu), mu, logvar


def load_encoder(run_dir) -> TrajectoryEncoder:
    """The frozen encoder a VAE run exported (eval mode, no gradients)."""
    from clear_models.train.checkpoint import load_exported, read_exported

    config = VaeConfig(**read_exported(run_dir, "encoder")["config"])
    encoder = load_exported(TrajectoryEncoder(config), run_dir, "encoder")
    return encoder.eval().requires_grad_(False)
