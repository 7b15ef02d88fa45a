"""Held-out scenes, chosen by a hash of their token: the same split on every machine, for any sharding."""

from __future__ import annotations

import hashlib

import numpy as np

from clear_data.errors import ConfigError


def heldout_mask(tokens, fraction: float) -> np.ndarray:
    """(N,) bool: a scene is held out when the first 8 bytes of sha256(token) fall below ``fraction``."""
    if not 0.0 <= fraction < 1.0:
        raise ConfigError(f"held-out fraction must be in [0, 1), got {fraction}")
    digests = np.array([int.from_bytes(hashlib.sha256(str(t).encode()).digest()[:8], "big") for t in tokens], dtype=np.uint64)
    return digests < np.uint64(int(fraction * 2**64)) if len(tokens) else np.zeros(0, dtype=bool)
