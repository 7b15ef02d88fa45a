"""Sizes of the CLEAR decoder as named presets, and the drift objective's settings."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError

TARGETS = ("paper", "drifting", "field")  # V_i = A_i − R_i (the paper's Eq. 3) | z_i + (A_i − R_i) (Drifting Models,
# plain-mean R) | z_i + V_i of a jointly normalised kernel field with a fixed point (clear_models/decoder/drift.py)


@dataclass(frozen=True)
class DecoderConfig:
    dim: int = 128  # token width
    scene_queries: int = 8  # learnable queries cross-attending to the feature tokens
    heads: int = 4
    depth: int = 4  # MLP-Mixer blocks
    token_hidden: int = 64  # token-mixing MLP width
    channel_hidden: int = 256  # channel-mixing MLP width
    noise_dim: int = 16  # per-candidate noise: what makes N candidates differ in one forward pass

    def __post_init__(self) -> None:
        if self.dim % self.heads or min(self.dim, self.scene_queries, self.depth, self.noise_dim) < 1:
            raise ConfigError(f"decoder: dim must split into heads and sizes be >= 1, got {self}")

    @property
    def tokens(self) -> int:
        """Tokens per candidate: scene queries, ego, command, noise."""
        return self.scene_queries + 3


@dataclass(frozen=True)
class DriftConfig:
    target: str = "field"  # see TARGETS; picked by measurement on the validation logs of a 3,024-scene world: "field"
    # halves the paper-literal target's min-ADE at every α and alone stays below constant velocity (README); "drifting"
    # (plain-mean R) has no fixed point and diverged
    temperature: float = 1.0  # soft assignment to positives: softmax(−‖z_i − V_pos‖² / temperature), latent units
    field_temperature: float = 0.5  # "field": kernel width as a fraction of the scene's mean positive-to-expert distance
    drift_weight: float = 1.0
    wta_weight: float = 1.0  # the WTA term is α · min_i ‖τ_i − τ_GT‖₁ (m per waypoint, heading × 10 m/rad)
    candidates: int = 16  # N per scene per training step
    alpha_low: float = 0.0  # α ~ U[alpha_low, alpha_high] per scene and step
    alpha_high: float = 1.0

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ConfigError(f"drift target must be one of {TARGETS}, got {self.target!r}")
        if min(self.temperature, self.field_temperature) <= 0 or self.candidates < 2 or not 0 <= self.alpha_low <= self.alpha_high <= 1:
            raise ConfigError(f"drift: need temperature > 0, candidates >= 2, 0 <= alpha_low <= alpha_high <= 1, got {self}")


PRESETS = {  # small: the default, ≥ 100 scenes/s at N = 64 on 2 CPU cores (pipelines/benchmarks/bench_decoder.py)
    "tiny": DecoderConfig(dim=32, scene_queries=4, heads=2, depth=2, token_hidden=16, channel_hidden=64, noise_dim=8),
    "small": DecoderConfig(dim=64, scene_queries=4, heads=4, depth=4, token_hidden=32, channel_hidden=128, noise_dim=16),
    "base": DecoderConfig(),
    "paper": DecoderConfig(dim=256, scene_queries=16, heads=8, depth=8, token_hidden=128, channel_hidden=1024, noise_dim=32),
}


def preset(name: str, **overrides) -> DecoderConfig:
    if name not in PRESETS:
        raise ConfigError(f"decoder: unknown preset {name!r} (have {', '.join(PRESETS)})")
    return DecoderConfig(**{**PRESETS[name].__dict__, **overrides})
