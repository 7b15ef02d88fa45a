"""PDM-Closed's internal scorers: the per-version rule that ranks its 15 simulated proposals.

v1.1 ranks by PDMS with EP normalised over the pool (spec pdm-score-v1.md §4.7, §12). v2 ranks
by the v2 ``PDMScorer``'s ``pdm_score`` with its default config and no human history
(epdms-v2.md §4, §6): NC·DAC·DDC·TLC · (5·EP + 5·TTC + 2·LK + 2·HC) / 14 with HC = 1, every
term from ``clear_data.pdm.scoring.epdms`` (the one v2 implementation).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from clear_data.errors import ConfigError
from clear_data.pdm import config
from clear_data.pdm.scoring.epdms import ep_v2, proposal_metrics_v2, scorer_pdm_score
from clear_data.pdm.scoring.scorer import ScoringContext, score_proposals

ProposalScorer = Callable[[np.ndarray, ScoringContext], np.ndarray]  # (P, 41, 11), context → (P,) scores


def v1_pool_pdms(simulated: np.ndarray, context: ScoringContext) -> np.ndarray:
    """PDMS of each proposal, EP normalised over all of them (``PDMScorer.score_proposals``, v1.1)."""
    return score_proposals(simulated, context, mode="pool").pdms


def v2_pool_pdm_score(simulated: np.ndarray, context: ScoringContext, scorer: config.ScorerConfig = config.ScorerConfig(),
                      sampling: config.Sampling = config.PROPOSAL_SAMPLING) -> np.ndarray:
    """The v2 scorer's ``pdm_score`` over a pool without human history (EC masked, HC = 1).  (N, 41, 11) → (N,)"""
    metrics = proposal_metrics_v2(simulated, context, None, scorer, sampling)
    ep = ep_v2(metrics.progress_raw, metrics.multiplicative, None, scorer.progress_distance_threshold_m)
    return scorer_pdm_score(metrics, ep, scorer)


_SCORERS: dict[str, ProposalScorer] = {"navsim_v1": v1_pool_pdms, "navsim_v2": v2_pool_pdm_score}


def scorer_for(pdm_config: config.PdmConfig) -> ProposalScorer:
    try:
        return _SCORERS[pdm_config.version]
    except KeyError:
        raise ConfigError(f"PDM-Closed: no internal scorer for version {pdm_config.version!r} (have {sorted(_SCORERS)})") from None
