"""Raw ego progress (spec §11.1): centre displacement along the PDM-Closed centreline, clipped at 0."""

from __future__ import annotations

import numpy as np

from clear_data.pdm.scoring.footprint import CENTER
from clear_data.pdm.spatial.path import PDMPath


def ego_progress(coords: np.ndarray, centerline: PDMPath) -> np.ndarray:
    """``project(centre at T−1) − project(centre at 0)``, ≥ 0; the projection saturates at the line ends.  (N, T, 5, 2) → (N,)"""
    s = centerline.project(coords[:, [0, -1], CENTER])  # (N, 2)
    return np.clip(s[:, 1] - s[:, 0], a_min=0, a_max=None)
