"""Drivable area compliance (DAC, spec §10.2): 0 if a footprint corner ever leaves the drivable area."""

from __future__ import annotations

import numpy as np

from clear_data.pdm.scoring.batch import MetricResult, SimulatedBatch


def drivable_area_compliance(batch: SimulatedBatch) -> MetricResult:
    """1 or 0 per proposal, with the first step a corner lies outside every roadblock, intersection or car park."""
    off = batch.areas.non_drivable  # (N, T)
    off_road = off.any(axis=-1)
    return MetricResult(np.where(off_road, 0.0, 1.0), np.where(off_road, np.argmax(off, axis=-1), np.inf))
