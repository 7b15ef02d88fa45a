"""Admission gates and selection settings of the positive sets (CLEAR's S_geom)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from clear_data.errors import ConfigError


@dataclass(frozen=True)
class AdmissionThresholds:
    """An entry is geometrically feasible when nc, dac, ddc ≥ their minimum and progress_m > min_progress_m.

    Defaults are the issue's rule (DAC = NC = DDC = 1, progress > 0); NC and DDC also take 0.5, so a
    minimum of 0.5 admits static-object contacts or a short wrong-way stretch.
    """

    min_nc: float = 1.0
    min_dac: float = 1.0
    min_ddc: float = 1.0
    min_progress_m: float = 0.0  # strict: progress_m must exceed it (m along the PDM-Closed centreline)

    def __post_init__(self) -> None:
        for name in ("min_nc", "min_dac", "min_ddc", "min_progress_m"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"positives: {name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class SelectionConfig:
    """Up to ``max_positives`` feasible entries by farthest-point sampling; ``seed`` picks the start."""

    max_positives: int = 32  # P
    seed: int = 0
    thresholds: AdmissionThresholds = field(default_factory=AdmissionThresholds)

    def __post_init__(self) -> None:
        if not isinstance(self.max_positives, int) or self.max_positives < 1:
            raise ConfigError(f"positives: max_positives must be an int >= 1, got {self.max_positives!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"positives: seed must be an int >= 0, got {self.seed!r}")
