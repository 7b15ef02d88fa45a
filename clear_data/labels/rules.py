"""Label rules: how one scene's unfiltered sub-scores become the stored labels, per consumer.

Pure functions of (K,) arrays. Every rule starts from what the official-evaluation path measured
for the K entries — sub-scores before the human filter, raw progress, PDM-Closed's masked
progress — and the metrics the human scored 0 on; they differ in EP's mask, the filter and the
aggregate (see :mod:`clear_data.labels.settings` for which consumer writes which):

* :func:`navsim_rule` — EP under the setting's mode from the unfiltered product, the filter's ones,
  the aggregate of the filtered values (``pdm_score`` then ``compute_final_scores`` in NAVSIM v2);
* :func:`ztrs_rule` — ZTRS ``pdm_score_full_v2``: the same EP and ones, ``pdm_score`` the aggregate
  from before the filter, ``ones(K)`` where the human's own ``pdm_score`` is 0;
* :func:`wote_rule` — WoTE's v1.0 ``PDMScorer._aggregate_scores``: DDC multiplicative,
  ``EP = raw·M / max_K(raw·M)`` (1 below the threshold, 0 where M = 0), ``M · (5 EP + 5 TTC + 2 C) / 12``.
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


def wote_rule(settings, values: dict, progress_raw: np.ndarray, reference_masked: float,
              failed: Sequence[str]) -> dict[str, np.ndarray]:
    """WoTE's NAVSIM v1.0 scoring of its K anchors scored together (no PDM-Closed in the batch)."""
    version = settings.version
    out = dict(values)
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
               failed: Sequence[str]) -> dict[str, np.ndarray]:
    """The labels of ``settings.rule``: every column of the version, the aggregate under its name.  (K,) each"""
    return RULES[settings.rule](settings, values, progress_raw, reference_masked, failed)
