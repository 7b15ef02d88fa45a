"""Sizes of the trajectory VAE, as named presets (DiT's size dict)."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError
from clear_data.trajectory.maneuvers import MANEUVER_NAMES


@dataclass(frozen=True)
class VaeConfig:
    latent_dim: int = 16  # the drift's space
    hidden: int = 256
    layers: int = 3  # hidden layers of the encoder and of the decoder
    num_poses: int = 8
    position_scale_m: float = 20.0  # x, y are divided by this before the network
    speed_scale_mps: float = 10.0  # the speed profile (per-step displacement / 0.5 s) is divided by this
    kl_weight: float = 1e-3  # β of the KL term: small, so codes keep the detail the drift must match
    maneuver_weight: float = 0.5  # weight of the auxiliary maneuver cross-entropy
    num_maneuvers: int = len(MANEUVER_NAMES)

    def __post_init__(self) -> None:
        if min(self.latent_dim, self.hidden, self.layers, self.num_poses) < 1 or self.kl_weight < 0:
            raise ConfigError(f"vae: sizes must be >= 1 and kl_weight >= 0, got {self}")

    @property
    def input_dim(self) -> int:
        return self.num_poses * 4  # x, y, heading, speed per pose


PRESETS = {
    "tiny": VaeConfig(latent_dim=8, hidden=64, layers=2),
    "small": VaeConfig(latent_dim=16, hidden=256, layers=3),
    "paper": VaeConfig(latent_dim=32, hidden=512, layers=4),
}


def preset(name: str, **overrides) -> VaeConfig:
    if name not in PRESETS:
        raise ConfigError(f"vae: unknown preset {name!r} (have {', '.join(PRESETS)})")
    base = PRESETS[name]
    return VaeConfig(**{**base.__dict__, **overrides})
