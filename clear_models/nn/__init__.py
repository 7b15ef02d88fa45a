"""Building blocks shared by CLEAR's networks (shapes on every line)."""

from clear_models.nn.blocks import (
    MLP,
    AlphaEmbedder,
    CrossAttentionStack,
    FinalLayer,
    MixerBlock,
    PatchEmbed,
    QueryPool,
    modulate,
)
from clear_models.nn.pca_codec import PcaCodec

__all__ = ["MLP", "AlphaEmbedder", "CrossAttentionStack", "FinalLayer", "MixerBlock", "PatchEmbed", "PcaCodec", "QueryPool", "modulate"]
