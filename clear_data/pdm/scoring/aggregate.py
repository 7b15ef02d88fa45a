"""How sub-scores become one score: ego-progress normalisation, the weighted mean, the human filter.

Pure functions of (N,) arrays; which rule, weights and order a version uses is data in
:mod:`clear_data.pdm.versions`. Floats are summed in the official row order (left to right over
the weighted metrics), so every aggregate is bit-identical to NAVSIM's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def _best(masked: np.ndarray, reference_masked) -> np.ndarray:
    """EP's denominator: the batch maximum of raw·M (``reference_masked`` None: over the N proposals
    together, as PDM-Closed scores its pool; else over [reference, proposal] for each proposal,
    as the official evaluation scores every candidate in a batch with PDM-Closed)."""
    if reference_masked is None:
        return np.full(masked.shape, np.max(masked) if len(masked) else 0.0)
    return np.maximum(np.asarray(reference_masked, dtype=np.float64), masked)


def ep_v1(progress_raw: np.ndarray, multiplicative: np.ndarray, reference_masked=None, threshold_m: float = 5.0) -> np.ndarray:
    """v1.1 EP: ``raw·M / max(raw·M)`` if that max exceeds the threshold, else 1 (0 where M = 0).  (N,) → (N,)"""
    masked = progress_raw * multiplicative
    best = _best(masked, reference_masked)
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = masked / best
    return np.where(best > threshold_m, normalised, np.where(multiplicative == 0.0, 0.0, 1.0))


def ep_v2(progress_raw: np.ndarray, multiplicative: np.ndarray, reference_masked=None, threshold_m: float = 5.0) -> np.ndarray:
    """v2 EP: ``clip(raw / max(raw·M), 0, 1)`` if that max exceeds the threshold, else 1 (failures keep their EP)."""
    best = _best(progress_raw * multiplicative, reference_masked)
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = np.clip(progress_raw / best, 0.0, 1.0)
    return np.where(best > threshold_m, normalised, 1.0)


def multiplicative_product(values: Mapping[str, np.ndarray], names: Sequence[str]) -> np.ndarray:
    """Π of the multiplicative sub-scores (values in {0, ½, 1}: exact in any order).  → (N,)"""
    out = np.asarray(values[names[0]], dtype=np.float64)
    for name in names[1:]:
        out = out * values[name]
    return out


def weighted_score(values: Mapping[str, np.ndarray], multiplicative: Sequence[str],
                   weighted: Sequence[tuple[str, float]]) -> np.ndarray:
    """``Π mult · Σ wᵢ·mᵢ / Σ wᵢ`` with a NaN metric (EC absent) and its weight dropped.  → (N,)

    ``compute_final_scores`` of both versions: v1 ``NC·DAC·(5·EP + 5·TTC + 2·C + 0·DDC) / 12``,
    v2 ``NC·DAC·DDC·TLC·(5·EP + 5·TTC + 2·LK + 2·HC + 2·EC) / 16`` (/ 14 without EC).
    """
    total_value, total_weight = 0.0, 0.0
    for name, weight in weighted:
        value = np.asarray(values[name], dtype=np.float64)
        missing = np.isnan(value)
        w = np.where(missing, 0.0, weight)
        total_value = total_value + np.where(missing, 0.0, value) * w
        total_weight = total_weight + w
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total_value / np.where(total_weight == 0.0, np.nan, total_weight)
    return multiplicative_product(values, multiplicative) * mean


def human_zero_metrics(human: Mapping[str, float], names: Sequence[str]) -> tuple[str, ...]:
    """Metrics the human expert itself scores exactly 0 on (0.5 does not count), in ``names`` order."""
    return tuple(name for name in names if human[name] == 0.0)


def apply_human_filter(values: Mapping[str, np.ndarray], failed_by_human: Sequence[str]) -> dict[str, np.ndarray]:
    """Every metric the human fails set to 1 for all candidates (``pdm_score.py``'s human penalty filter)."""
    out = dict(values)
    for name in failed_by_human:
        out[name] = np.ones_like(values[name])
    return out
