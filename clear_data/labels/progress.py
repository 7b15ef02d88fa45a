"""EP normalisation modes: how the field's label generators turn raw progress into EP.

Every mode is a pure function of the same operands as NAVSIM's own EP rules in
:mod:`clear_data.pdm.scoring.aggregate` — raw progress (N,), the multiplicative product (N,),
PDM-Closed's masked progress, the 5 m threshold — and reuses them where it is one of them:

* ``official`` — the version's rule, each entry paired with PDM-Closed (what ``clear-data score``
  and the leaderboard do): v1.1 ``ep_v1``, v2 ``ep_v2`` with the reference;
* ``gen_gt`` — GTRS/ZTRS ``PROGRESS_MODE=gen_gt`` (ZTRS ``pdm_scorer._aggregate_pdm_scores``):
  ``m_i / max(m_i, m_0)`` with ``m = raw · product`` when that max exceeds the threshold, else 1.
  Unlike v2 the numerator is the *masked* progress (a failing entry gets 0, NC = 0.5 halves it)
  and a failing entry below the threshold keeps 1 (the "→ 0" case in their comment is not coded);
* ``pool`` — the version's rule over the K entries together, no PDM-Closed in the batch: WoTE's
  multi-trajectory scoring (v1: ``m_k / max_j m_j``, below the threshold 1, or 0 if failing).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from clear_data.pdm.versions import MetricVersion

PROGRESS_MODES = ("official", "gen_gt", "pool")


def gen_gt_progress(progress_raw: np.ndarray, multiplicative: np.ndarray, reference_masked: float,
                    threshold_m: float = 5.0) -> np.ndarray:
    """GTRS/ZTRS gen_gt EP: ``m_i / max(m_i, m_0)`` above the threshold, else 1.  (N,) → (N,)"""
    masked = progress_raw * multiplicative
    best = np.maximum(np.float64(reference_masked), masked)  # the pairwise denominator of the official rule
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = masked / best
    return np.where(best > threshold_m, normalised, 1.0)


def _official(version: MetricVersion, raw, multiplicative, reference_masked, threshold_m):
    return version.progress(raw, multiplicative, reference_masked, threshold_m)


def _gen_gt(version: MetricVersion, raw, multiplicative, reference_masked, threshold_m):
    return gen_gt_progress(raw, multiplicative, reference_masked, threshold_m)


def _pool(version: MetricVersion, raw, multiplicative, reference_masked, threshold_m):
    return version.progress(raw, multiplicative, None, threshold_m)  # None: normalised over the N entries


RULES: dict[str, Callable] = {"official": _official, "gen_gt": _gen_gt, "pool": _pool}


def normalised_progress(mode: str, version: MetricVersion, progress_raw: np.ndarray, multiplicative: np.ndarray,
                        reference_masked: float) -> np.ndarray:
    """EP of N entries under ``mode`` (one of :data:`PROGRESS_MODES`).  (N,) → (N,)"""
    return RULES[mode](version, np.asarray(progress_raw, dtype=np.float64), np.asarray(multiplicative, dtype=np.float64),
                       reference_masked, version.config.scorer.progress_distance_threshold_m)
