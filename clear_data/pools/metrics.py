"""The metric versions a pool is scored with, and its column names (``<metric>_<sub-score>``).

Column names are fixed so the ``candidates`` / ``schemes`` / ``labels`` schemas hold both metric
sets whichever were computed; a set that was not computed is null.

Pools pair each candidate with the PDM-Closed reference for EP, as the official evaluation does.
EPDMS in a pool has no EC: EC pairs candidate k with candidate k of the preceding scene, and pool
candidates of two scenes are unrelated draws, so ``epdms_ec`` is NaN and EPDMS uses the
14-weight denominator, as the official one-stage evaluation does without a previous frame.
"""

from __future__ import annotations

import numpy as np

from clear_data.errors import ConfigError
from clear_data.pdm.scoring.evaluate import CandidateScores
from clear_data.pdm.versions import EPDMS, PDMS, MetricVersion, metric_version

ALL_METRICS = (PDMS, EPDMS)  # column order in the pool tables
CHOICES = ("pdms", "epdms", "both")


def pool_versions(choice: str) -> tuple[MetricVersion, ...]:
    """``--metric pdms|epdms|both`` (or a version alias) → the versions to compute, pdms first."""
    if choice == "both":
        return ALL_METRICS
    try:
        return (metric_version(choice),)
    except ConfigError:
        raise ConfigError(f"--metric must be one of {CHOICES}, got {choice!r}") from None


def column(version: MetricVersion, name: str) -> str:
    """Pool-table column of a sub-score or provenance field; the aggregate is named after the version."""
    return version.name if name == version.name else f"{version.name}_{name}"


def score_columns(version: MetricVersion, scores: CandidateScores, rows: slice | np.ndarray) -> dict[str, np.ndarray]:
    """Sub-scores and provenance of ``rows``, keyed by pool-table column."""
    out = {column(version, name): np.asarray(scores[name], dtype=np.float64)[rows] for name in version.columns}
    for name, _ in version.provenance:
        out[column(version, name)] = np.asarray(scores[name])[rows]
    return out
