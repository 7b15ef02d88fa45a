"""Torch twin of :mod:`clear_data.trajectory.pca`: the frozen PCA decoder inside a model.

Same encoding (headings unwrapped along the trajectory, scaled to metres) and the same numbers as
the numpy functions; the basis lives in non-trainable buffers so ``.to(device, dtype)`` moves it
and gradients flow to the coefficients only.
"""

from __future__ import annotations

import math

import torch

from clear_data.errors import ShapeError
from clear_data.trajectory.pca import PcaBasis


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


class PcaCodec(torch.nn.Module):
    """``encode``: (B, T, 3) poses → (B, K); ``decode`` / ``forward``: (B, K) → (B, T, 3)."""

    mean: torch.Tensor  # (D,)
    components: torch.Tensor  # (K, D)
    scale: torch.Tensor  # (3,) feature scale per pose column: 1, 1, heading_scale_m

    def __init__(self, basis: PcaBasis, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.num_poses = basis.num_poses
        self.n_components = basis.n_components
        self.register_buffer("mean", torch.as_tensor(basis.mean, dtype=dtype))
        self.register_buffer("components", torch.as_tensor(basis.components, dtype=dtype))
        self.register_buffer("scale", torch.tensor([1.0, 1.0, basis.heading_scale_m], dtype=dtype))

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        if poses.ndim != 3 or poses.shape[1:] != (self.num_poses, 3):
            raise ShapeError(f"pca: poses must be (B, {self.num_poses}, 3), got {tuple(poses.shape)}")
        steps = torch.diff(poses[..., 2], dim=-1, prepend=torch.zeros_like(poses[..., :1, 2]))  # (B, T)
        theta = torch.cumsum(torch.atan2(torch.sin(steps), torch.cos(steps)), dim=-1)  # (B, T) unwrapped
        feats = torch.stack([poses[..., 0], poses[..., 1], theta], dim=-1) * self.scale  # (B, T, 3)
        return (feats.reshape(poses.shape[0], -1) - self.mean) @ self.components.T  # (B, K)

    def decode(self, coefficients: torch.Tensor, wrap: bool = True) -> torch.Tensor:
        if coefficients.ndim != 2 or coefficients.shape[1] != self.n_components:
            raise ShapeError(f"pca: coefficients must be (B, {self.n_components}), got {tuple(coefficients.shape)}")
        feats = coefficients @ self.components + self.mean  # (B, D)
        poses = feats.reshape(coefficients.shape[0], self.num_poses, 3) / self.scale  # (B, T, 3)
        if wrap:
            poses = torch.cat([poses[..., :2], _wrap(poses[..., 2:])], dim=-1)
        return poses

    def forward(self, coefficients: torch.Tensor) -> torch.Tensor:
        return self.decode(coefficients)
