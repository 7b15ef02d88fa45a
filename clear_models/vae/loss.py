"""The VAE objective as a pure function: L1 reconstruction in metres, β-weighted KL, maneuver cross-entropy."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from clear_models.vae.config import VaeConfig

HEADING_SCALE_M = 10.0  # metres per radian in the reconstruction term (as the PCA basis weighs headings)


def unwrap_heading(poses: torch.Tensor) -> torch.Tensor:
    """(B, T, 3) with headings unwrapped along the trajectory (what the decoder reproduces)."""
    step = torch.diff(poses[..., 2], dim=-1, prepend=torch.zeros_like(poses[..., :1, 2]))
    heading = torch.cumsum(torch.atan2(torch.sin(step), torch.cos(step)), dim=-1)
    return torch.cat([poses[..., :2], heading[..., None]], dim=-1)


def position_error(recon: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean waypoint error (m) per trajectory.  (B, T, 3) × 2 → (B,)"""
    return torch.linalg.vector_norm(recon[..., :2] - poses[..., :2], dim=-1).mean(dim=-1)


def vae_loss(recon: torch.Tensor, logits: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor, poses: torch.Tensor,
             maneuver: torch.Tensor, config: VaeConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """recon (B, T, 3), logits (B, M), mu / logvar (B, Z), poses (B, T, 3), maneuver (B,) int64 → loss, terms."""
    target = unwrap_heading(poses)
    l1 = (recon[..., :2] - target[..., :2]).abs().sum(-1) + HEADING_SCALE_M * (recon[..., 2] - target[..., 2]).abs()
    reconstruction = l1.mean()  # m per waypoint
    kl = (-0.5 * (1 + logvar - mu.square() - logvar.exp()).sum(-1)).mean()  # nats per trajectory
    ce = F.cross_entropy(logits, maneuver)
    loss = reconstruction + config.kl_weight * kl + config.maneuver_weight * ce
    return loss, {"reconstruction_m": float(reconstruction.detach()), "kl": float(kl.detach()), "maneuver_ce": float(ce.detach())}
