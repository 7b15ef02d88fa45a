"""The CLEAR decoder: scene queries over the feature tokens, ego and command tokens, per-candidate noise,
MLP-Mixer blocks under adaLN(α), and the frozen PCA basis that turns F_traj into waypoints.

One forward pass makes N candidates of B scenes: the scene context (query pooling, ego, command)
is computed once per scene and shared by its N candidates, which differ by their noise token only;
α modulates every block through adaLN-Zero, one conditioning vector per scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from clear_data.pools.inputs import EGO_DIM
from clear_data.trajectory.pca import PcaBasis
from clear_models.data.batch import PlannerInputs
from clear_models.decoder.config import DecoderConfig
from clear_models.nn.blocks import MLP, AlphaEmbedder, FinalLayer, MixerBlock, PatchEmbed, QueryPool
from clear_models.nn.pca_codec import PcaCodec


@dataclass
class DecoderOutput:
    features: torch.Tensor  # (B, N, dim) F_traj, what the scorer reads
    coefficients: torch.Tensor  # (B, N, K) PCA coefficients
    poses: torch.Tensor  # (B, N, 8, 3) waypoints, ego frame


class ClearDecoder(nn.Module):
    def __init__(self, config: DecoderConfig, feature_tokens: int, feature_dim: int, basis: PcaBasis):
        super().__init__()
        self.config = config
        d = config.dim
        self.embed = PatchEmbed(feature_tokens, feature_dim, d)
        self.queries = QueryPool(config.scene_queries, d, config.heads)
        self.ego = MLP(EGO_DIM, d, d)
        self.command = nn.Linear(4, d)
        self.noise = MLP(config.noise_dim, d, d)
        self.position = nn.Parameter(torch.zeros(config.tokens, d))  # which slot is which token
        nn.init.trunc_normal_(self.position, std=0.02)
        self.alpha = AlphaEmbedder(d)
        self.blocks = nn.ModuleList(MixerBlock(config.tokens, d, config.token_hidden, config.channel_hidden, d)
                                    for _ in range(config.depth))
        self.final = FinalLayer(d, d, d)
        self.pca = PcaCodec(basis)
        self.head = nn.Linear(d, basis.n_components)  # F_traj → coefficients (the final layer is zero-initialised, so
        nn.init.zeros_(self.head.bias)                # at init F_traj = 0 and every candidate is the PCA mean)
        self.register_buffer("coefficient_scale", torch.as_tensor(basis.explained_variance, dtype=torch.float32).sqrt())

    def context(self, inputs: PlannerInputs) -> torch.Tensor:
        """(B, L−1, dim): scene summary, ego token, command token — the part the N candidates share."""
        scene = self.queries(self.embed(inputs.features))  # (B, Q, d)
        return torch.cat([scene, self.ego(inputs.ego)[:, None], self.command(inputs.command)[:, None]], dim=1)

    def forward(self, inputs: PlannerInputs, alpha: torch.Tensor, noise: torch.Tensor) -> DecoderOutput:
        """alpha (B,) in [0, 1], noise (B, N, noise_dim) → N candidates per scene."""
        b, n = noise.shape[:2]
        context = self.context(inputs)  # (B, L−1, d)
        tokens = torch.cat([context[:, None].expand(b, n, -1, -1), self.noise(noise)[:, :, None]], dim=2)  # (B, N, L, d)
        x = tokens + self.position
        c = self.alpha(alpha)[:, None]  # (B, 1, d): one conditioning vector per scene, shared by its candidates
        for block in self.blocks:
            x = block(x, c)  # (B, N, L, d)
        features = self.final(x.mean(dim=2), c)  # (B, N, d) F_traj
        coefficients = self.head(features) * self.coefficient_scale  # (B, N, K)
        poses = self.pca.decode(coefficients.reshape(b * n, -1)).reshape(b, n, -1, 3)  # (B, N, 8, 3)
        return DecoderOutput(features, coefficients, poses)
