"""Frozen visual backbones for the features stage (V-JEPA 2 / Drive-JEPA)."""
