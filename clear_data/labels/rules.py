"""Label rules: how one scene's unfiltered sub-scores become the stored labels, per consumer.

Pure functions of (K,) arrays. Every rule starts from what the official-evaluation path measured
for the K entries — sub-scores before the human filter, raw progress, PDM-Closed's masked
progress — and the metrics the human scored 0 on; they differ in EP's mask, the filter and the
aggregate (see :mod:`clear_data.labels.settings` for which consumer writes which):

* :func:`navsim_rule` — EP under the setting's mode from the unfiltered product, the filter's ones,
  the aggregate of the filtered values (``pdm_score`` then ``compute_final_scores`` in NAVSIM v2);
* :func:`ztrs_rule` — ZTRS ``pdm_score_full_v2``: the same EP and ones, ``pdm_score`` the aggregate
  from before the filter, ``ones(K)`` where the human's own ``pdm_score`` is 0;
* :func:`wote_rule` — WoTE's v1.0 ``PDMScorer``: DDC multiplicative, ``EP = raw·M / max_K(raw·M)``
  (1 below the threshold, 0 where M = 0), ``M · (5 EP + 5 TTC + 2 C) / 12``; and v1.0's DDC
  (:func:`ddc_v1_0`), whose 1 s window runs over the proposal axis, so an anchor's DDC sums the
  oncoming travel of itself and the 10 anchors before it, step by step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from clear_data.labels.progress import normalised_progress
from clear_data.pdm.scoring.aggregate import apply_human_filter, ep_v1, multiplicative_product, weighted_score

WOTE_MULTIPLICATIVE = ("nc", "dac", "ddc")  # WoTE pdm_enums.MultiMetricIndex
WOTE_WEIGHTED = (("ep", 5.0), ("ttc", 5.0), ("comfort", 2.0))  # WeightedMetricIndex order, PDMScorerConfig weights


def navsim_rule(settings, values: dict, progress_raw: np.ndarray, reference_masked: float,
                failed: Sequence[str]) -> dict[str, np.ndarray]:
    """The official order: EP from the unfiltered product, the filter, the aggregate of what is left."""
    version = settings.version
    out = _with_progress(settings, values, progress_raw, reference_masked)
    out = apply_human_filter(out, failed)
    out[version.name] = version.aggregate(out)
    return out


def ztrs_rule(settings, values: dict, progress_raw: np.ndarray, reference_masked: float,
              failed: Sequence[str]) -> dict[str, np.ndarray]:
    """ZTRS ``pdm_score_full_v2``: the aggregate kept from before the filter, ones where the human's is 0.

    The human, scored alone, has EP 1 (normalised by itself) and so a ``pdm_score`` of 0 exactly
    when one of the version's multiplicative metrics is among those it failed.
    """
    version = settings.version
    before = _with_progress(settings, values, progress_raw, reference_masked)
    score = version.aggregate(before)
    out = apply_human_filter(before, failed)
    human_score_zero = any(name in failed for name in version.multiplicative)
    out[version.name] = np.ones_like(score) if human_score_zero else score
    return out


def ddc_v1_0(oncoming_m: np.ndarray, horizon: int, compliance_m: float, violation_m: float) -> np.ndarray:
    """NAVSIM v1.0's DDC of K proposals scored together, as WoTE's ``pdm_scorer.py`` computes it.  (K, T) → (K,)

    Its window ``oncoming_progress[max(0, i − h) : i + 1]`` slices the first (proposal) axis and
    Python's ``sum`` adds those rows left to right, so proposal i's worst step is
    ``max_t Σ_{j = i−h … i} oncoming[j, t]``: it depends on the anchors' order (v1.1 slices time).
    """
    oncoming = np.asarray(oncoming_m, dtype=np.float64)
    windows = np.empty_like(oncoming)
    for i in range(len(oncoming)):
        total = 0
        for row in oncoming[max(0, i - horizon):i + 1]:
            total = total + row
        windows[i] = total
    worst = windows.max(axis=-1)
    return np.where(worst < compliance_m, 1.0, np.where(worst < violation_m, 0.5, 0.0))


def wote_rule(settings, values: dict, progress_raw: np.ndarray, reference_masked: float,
              failed: Sequence[str], oncoming_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """WoTE's NAVSIM v1.0 scoring of its K anchors scored together (no PDM-Closed in the batch).

    ``oncoming_m`` (K, 41): each anchor's per-step oncoming travel, for v1.0's DDC (None: DDC as measured).
    """
    version = settings.version
    out = dict(values)
    if oncoming_m is not None:
        scorer = version.config.scorer
        horizon = int(scorer.driving_direction_horizon_s / version.config.proposal_sampling.interval_s)
        out["ddc"] = ddc_v1_0(oncoming_m, horizon, scorer.driving_direction_compliance_threshold_m,
                              scorer.driving_direction_violation_threshold_m)
    product = multiplicative_product(out, WOTE_MULTIPLICATIVE)
    out["ep"] = ep_v1(np.asarray(progress_raw, dtype=np.float64), product, None,
                      version.config.scorer.progress_distance_threshold_m)
    out[version.name] = weighted_score(out, WOTE_MULTIPLICATIVE, WOTE_WEIGHTED)
    return out


def _with_progress(settings, values: dict, progress_raw: np.ndarray, reference_masked: float) -> dict[str, np.ndarray]:
    version = settings.version
    out = dict(values)
    product = multiplicative_product(out, version.multiplicative)  # before the filter, as score_candidates
    out["ep"] = normalised_progress(settings.progress_mode, version, progress_raw, product, reference_masked)
    return out


RULES = {"navsim": navsim_rule, "ztrs": ztrs_rule, "wote": wote_rule}


def apply_rule(settings, values: dict, progress_raw: np.ndarray, reference_masked: float,
               failed: Sequence[str], oncoming_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The labels of ``settings.rule``: every column of the version, the aggregate under its name.  (K,) each

    ``oncoming_m`` (K, 41): the entries' per-step oncoming travel, which rule ``wote`` needs for v1.0's DDC.
    """
    if settings.rule == "wote":
        return wote_rule(settings, values, progress_raw, reference_masked, failed, oncoming_m)
    return RULES[settings.rule](settings, values, progress_raw, reference_masked, failed)
