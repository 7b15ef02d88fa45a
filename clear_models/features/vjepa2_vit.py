"""The V-JEPA 2 video ViT as its training checkpoints store it (Drive-JEPA's published weights are one).

A V-JEPA 2 training run saves ``torch.save({"encoder", "predictor", "target_encoder", "opt", "epoch",
…})``; the frozen backbone downstream work reads is ``target_encoder`` (the EMA encoder), keys
``module.backbone.<name>`` under DDP. This module holds exactly those parameter names
(``patch_embed.proj``, ``blocks.<i>.{norm1, attn.qkv, attn.proj, norm2, mlp.fc1, mlp.fc2}``, ``norm``),
so the state dict loads as it is, fused ``qkv`` included.

Semantics (V-JEPA 2, ``use_rope=True``): a Conv3d of kernel = stride = (tubelet, patch, patch) cuts
the clip into tokens ordered frame, row, column; each block is pre-norm attention + GELU MLP
(LayerNorm eps 1e-6); attention applies 3-D rotary embeddings to q and k: the head dimension's first
three slices of ``2·⌊⌊head_dim/3⌋/2⌋`` channels rotate by the token's frame, row and column index
(adjacent channel pairs, frequencies ``10000^(-2j/slice)``), the rest stays as it is. Positions come
from the token grid's own height *and* width, so a 256 × 512 input (16 × 32 patches) puts every
token where it is — transformers' ``VJEPA2Model`` assumes a square grid and would not.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from clear_data.errors import ConfigError

# heads of the published sizes (the weights do not say): vit_large / huge / giant(_rope) / gigantic
HEADS_BY_WIDTH = {1024: 16, 1280: 16, 1408: 16, 1664: 16}
ENCODER_KEYS = ("target_encoder", "encoder")  # the EMA encoder first, as downstream V-JEPA 2 code reads it


@dataclass(frozen=True)
class VitShape:
    dim: int
    depth: int
    heads: int
    mlp_hidden: int
    patch: int
    tubelet: int
    qkv_bias: bool

    @property
    def head_dim(self) -> int:
        return self.dim // self.heads


def rotate(x: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """Rotary embedding of ``x`` (B, H, N, d) by integer ``position`` (N,): adjacent channel pairs turn by
    position · 10000^(-2j/d)."""
    d = x.shape[-1]
    omega = 1.0 / 10000 ** (torch.arange(d // 2, dtype=x.dtype, device=x.device) / (d / 2.0))  # (d/2,)
    angle = position.to(x.dtype)[:, None] * omega  # (N, d/2)
    sin, cos = angle.sin().repeat_interleave(2, -1), angle.cos().repeat_interleave(2, -1)  # (N, d)
    pairs = x.unflatten(-1, (-1, 2))  # (B, H, N, d/2, 2)
    turned = torch.stack((-pairs[..., 1], pairs[..., 0]), -1).flatten(-2)  # (B, H, N, d)
    return x * cos + turned * sin


def grid_positions(t: int, h: int, w: int, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(frame, row, column) index of each of the t·h·w tokens, frame-major: three (N,) tensors."""
    ids = torch.arange(t * h * w, device=device)
    return ids // (h * w), (ids % (h * w)) // w, ids % w


class RopeAttention(nn.Module):
    def __init__(self, shape: VitShape):
        super().__init__()
        self.heads, self.slice = shape.heads, 2 * ((shape.head_dim // 3) // 2)
        self.qkv = nn.Linear(shape.dim, 3 * shape.dim, bias=shape.qkv_bias)
        self.proj = nn.Linear(shape.dim, shape.dim)

    def forward(self, x: torch.Tensor, grid: tuple[int, int, int]) -> torch.Tensor:
        b, n, c = x.shape  # (B, N, D)
        q, k, v = self.qkv(x).unflatten(-1, (3, self.heads, -1)).permute(2, 0, 3, 1, 4)  # 3 × (B, H, N, d)
        s = self.slice
        parts_q, parts_k = [], []
        for axis, position in enumerate(grid_positions(*grid, device=x.device)):
            parts_q.append(rotate(q[..., axis * s:(axis + 1) * s], position))
            parts_k.append(rotate(k[..., axis * s:(axis + 1) * s], position))
        q = torch.cat([*parts_q, q[..., 3 * s:]], -1)  # (B, H, N, d)
        k = torch.cat([*parts_k, k[..., 3 * s:]], -1)
        out = F.scaled_dot_product_attention(q, k, v)  # (B, H, N, d)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Mlp(nn.Module):
    def __init__(self, shape: VitShape):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(shape.dim, shape.mlp_hidden), nn.Linear(shape.mlp_hidden, shape.dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, shape: VitShape):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(shape.dim, eps=1e-6), nn.LayerNorm(shape.dim, eps=1e-6)
        self.attn, self.mlp = RopeAttention(shape), Mlp(shape)

    def forward(self, x: torch.Tensor, grid: tuple[int, int, int]) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), grid)  # (B, N, D)
        return x + self.mlp(self.norm2(x))


class PatchEmbed3D(nn.Module):
    def __init__(self, shape: VitShape):
        super().__init__()
        size = (shape.tubelet, shape.patch, shape.patch)
        self.proj = nn.Conv3d(3, shape.dim, kernel_size=size, stride=size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (B, 3, T, H, W) → (B, t·h·w, D)


class VJepa2Vit(nn.Module):
    """The encoder: ``(B, T, 3, H, W)`` normalised clips → ``(B, t·h·w, D)`` last hidden states (after ``norm``)."""

    def __init__(self, shape: VitShape):
        super().__init__()
        self.shape = shape
        self.patch_embed = PatchEmbed3D(shape)
        self.blocks = nn.ModuleList(Block(shape) for _ in range(shape.depth))
        self.norm = nn.LayerNorm(shape.dim, eps=1e-6)

    def grid(self, frames: int, height: int, width: int) -> tuple[int, int, int]:
        p = self.shape.patch
        return max(frames, self.shape.tubelet) // self.shape.tubelet, height // p, width // p

    def forward(self, clips: torch.Tensor) -> torch.Tensor:
        b, t, _, h, w = clips.shape
        if t < self.shape.tubelet:  # a clip shorter than a tubelet: repeat its frames (as V-JEPA 2 pads)
            clips = clips.repeat_interleave(self.shape.tubelet // t + 1, dim=1)[:, :self.shape.tubelet]
        grid = self.grid(t, h, w)
        x = self.patch_embed(clips.transpose(1, 2))  # (B, N, D)
        for block in self.blocks:
            x = block(x, grid)
        return self.norm(x)


def encoder_state(raw: dict, path: Path) -> dict[str, torch.Tensor]:
    """The backbone's state dict from a training checkpoint: ``target_encoder`` (else ``encoder``, else the
    dict itself), the DDP ``module.`` and wrapper ``backbone.`` prefixes removed."""
    for key in ENCODER_KEYS:
        if isinstance(raw.get(key), dict):
            raw = raw[key]
            break
    state = {}
    for name, value in raw.items():
        if not isinstance(value, torch.Tensor):
            continue
        for prefix in ("module.", "backbone."):
            name = name.removeprefix(prefix)
        state[name] = value
    if "patch_embed.proj.weight" not in state:
        raise ConfigError(f"--checkpoint {path}: not a V-JEPA 2 training checkpoint (no target_encoder with "
                          "module.backbone.patch_embed.proj.weight)")
    if "pos_embed" in state:
        raise ConfigError(f"--checkpoint {path}: a V-JEPA checkpoint with absolute position embeddings; only the "
                          "RoPE encoders of V-JEPA 2 (use_rope) are supported")
    if any(".mlp.fc3." in k for k in state):
        raise ConfigError(f"--checkpoint {path}: a SwiGLU (use_silu) V-JEPA 2 encoder; only the GELU MLP is supported")
    return state


def shape_of(state: dict[str, torch.Tensor], heads: int | None = None) -> VitShape:
    """The ViT's sizes read off its weights (the head count from the published sizes, or dim // 64)."""
    proj = state["patch_embed.proj.weight"]  # (D, 3, tubelet, patch, patch)
    dim = proj.shape[0]
    depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
    return VitShape(dim, depth, heads or HEADS_BY_WIDTH.get(dim, max(dim // 64, 1)),
                    state["blocks.0.mlp.fc1.weight"].shape[0], proj.shape[3], proj.shape[2],
                    "blocks.0.attn.qkv.bias" in state)


def load_training_checkpoint(path: Path, heads: int | None = None) -> VJepa2Vit:
    """The frozen encoder of a V-JEPA 2 training checkpoint (``.pt``); tensors only (``weights_only``)."""
    try:
        raw = torch.load(str(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as exc:  # say what, not a traceback
        raise ConfigError(f"--checkpoint {path}: cannot read it as a torch checkpoint of tensors ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0][:200]})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"--checkpoint {path}: expected a dict (a V-JEPA 2 training checkpoint), got {type(raw).__name__}")
    state = encoder_state(raw, path)
    model = VJepa2Vit(shape_of(state, heads))
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ConfigError(f"--checkpoint {path}: the encoder's weights do not fit a V-JEPA 2 ViT (missing "
                          f"{sorted(missing)[:4]}, unexpected {sorted(unexpected)[:4]})")
    return model.eval().requires_grad_(False)
