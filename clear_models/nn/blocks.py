"""Blocks of CLEAR's networks: MLP, α embedding, adaLN-modulated MLP-Mixer block, patch embedding,
learned-query cross-attention pooling.

The Mixer block follows DiT's adaLN-Zero: the conditioning vector c (here from α) regresses a
shift, a scale and a gate for each of the block's two sub-layers; the regression is zero-initialised,
so at initialisation every block is the identity and conditioning is learned from there
(Peebles & Xie 2023, §3.2). The paper's γ(α) ⊙ LayerNorm(x) + β(α) is ``modulate`` with
γ = 1 + scale.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class MLP(nn.Module):
    """Linear → GELU → Linear."""

    def __init__(self, dim: int, hidden: int, out: int | None = None):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU(approximate="tanh")
        self.fc2 = nn.Linear(hidden, out or dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """(..., L, D) LayerNorm output, (..., D) shift and scale → γ ⊙ x + β with γ = 1 + scale (per row of L)."""
    return x * (1 + scale.unsqueeze(-2)) + shift.unsqueeze(-2)


class AlphaEmbedder(nn.Module):
    """α ∈ [0, 1] → conditioning vector (B, D): sinusoidal features of α, then a small MLP (DiT's
    TimestepEmbedder with α·1000 as the 'timestep')."""

    def __init__(self, dim: int, frequencies: int = 64):
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(nn.Linear(frequencies, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, alpha: torch.Tensor) -> torch.Tensor:
        half = self.frequencies // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=alpha.device, dtype=torch.float32) / half)
        angles = (alpha.float() * 1000.0)[:, None] * freqs[None]  # (B, half)
        return self.mlp(torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1))  # (B, D)


class MixerBlock(nn.Module):
    """MLP-Mixer block (token mixing over L, then channel mixing over D), each sub-layer adaLN-Zero
    modulated by the conditioning vector: x + gate ⊙ f(modulate(LN(x), shift, scale))."""

    def __init__(self, tokens: int, dim: int, token_hidden: int, channel_hidden: int, cond_dim: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.token_mlp = MLP(tokens, token_hidden)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.channel_mlp = MLP(dim, channel_hidden)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 6 * dim))
        nn.init.zeros_(self.adaLN_modulation[-1].weight)  # adaLN-Zero: the block starts as the identity
        nn.init.zeros_(self.adaLN_modulation[-1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """x (..., L, D), c (..., C) broadcastable to x's leading dims → (..., L, D)."""
        shift1, scale1, gate1, shift2, scale2, gate2 = self.adaLN_modulation(c).chunk(6, dim=-1)  # 6 × (..., D)
        h = modulate(self.norm1(x), shift1, scale1)  # (..., L, D)
        x = x + gate1.unsqueeze(-2) * self.token_mlp(h.transpose(-1, -2)).transpose(-1, -2)  # mix across tokens
        h = modulate(self.norm2(x), shift2, scale2)
        return x + gate2.unsqueeze(-2) * self.channel_mlp(h)  # mix across channels


class FinalLayer(nn.Module):
    """DiT's final layer: adaLN-modulated LayerNorm, then a zero-initialised projection (the model's output
    starts at zero: here the mean trajectory of the PCA basis)."""

    def __init__(self, dim: int, out: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 2 * dim))
        self.linear = nn.Linear(dim, out)
        for layer in (self.adaLN_modulation[-1], self.linear):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """x (..., D), c (..., C) → (..., out)."""
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return self.linear(self.norm(x) * (1 + scale) + shift)


class PatchEmbed(nn.Module):
    """Feature tokens (B, T, D_in) — patchified rasters or backbone tokens — to the model width, plus a
    learned position embedding per token slot."""

    def __init__(self, tokens: int, in_dim: int, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(in_dim)
        self.proj = nn.Linear(in_dim, dim)
        self.position = nn.Parameter(torch.zeros(1, tokens, dim))
        nn.init.trunc_normal_(self.position, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(self.norm(x)) + self.position  # (B, T, dim)


class QueryPool(nn.Module):
    """Q learnable queries cross-attending to a token set: (B, T, D) → (B, Q, D) (the paper's scene queries)."""

    def __init__(self, queries: int, dim: int, heads: int):
        super().__init__()
        self.queries = nn.Parameter(torch.zeros(1, queries, dim))
        nn.init.trunc_normal_(self.queries, std=0.02)
        self.attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        self.mlp = MLP(dim, 4 * dim)

    def forward(self, memory: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """memory (B, T, D), mask (B, T) True = valid → (B, Q, D)."""
        q = self.queries.expand(len(memory), -1, -1)
        pooled, _ = self.attention(q, memory, memory, key_padding_mask=None if mask is None else ~mask, need_weights=False)
        pooled = pooled + q
        return pooled + self.mlp(self.norm(pooled))


class CrossAttentionStack(nn.Module):
    """Query tokens reading a memory through a pre-norm ``nn.TransformerDecoder`` (self-attention among the
    queries, cross-attention to the memory, MLP): the scheduler's learned queries over H_LLM, the scorer's
    candidates over H_LLM or the visual features. Both sides are projected to ``dim`` first."""

    def __init__(self, query_dim: int, memory_dim: int, dim: int, heads: int, depth: int):
        super().__init__()
        self.query = nn.Linear(query_dim, dim)
        self.memory = nn.Sequential(nn.LayerNorm(memory_dim), nn.Linear(memory_dim, dim))
        layer = nn.TransformerDecoderLayer(dim, heads, 4 * dim, dropout=0.0, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, depth)
        self.norm = nn.LayerNorm(dim)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor, memory_mask: torch.Tensor | None = None) -> torch.Tensor:
        """queries (B, Q, query_dim), memory (B, M, memory_dim), memory_mask (B, M) True = valid → (B, Q, dim)."""
        pad = None if memory_mask is None else ~memory_mask
        out = self.decoder(self.query(queries), self.memory(memory), memory_key_padding_mask=pad)
        return self.norm(out)
