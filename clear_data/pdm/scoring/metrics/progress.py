"""Raw ego progress (spec §11.1): centre displacement along the PDM-Closed centreline, clipped at 0."""

from __future__ import annotations

import numpy as np

from clear_data.pdm.scoring.batch import SimulatedBatch
from clear_data.pdm.scoring.footprint import CENTER


def ego_progress(batch: SimulatedBatch) -> np.ndarray:
    """``project(centre at T−1) − project(centre at 0)``, ≥ 0; the projection saturates at the line ends.  → (N,) m"""
    s = batch.context.centerline.project(batch.footprint.coords[:, [0, -1], CENTER])  # (N, 2)
    return np.clip(s[:, 1] - s[:, 0], a_min=0, a_max=None)
