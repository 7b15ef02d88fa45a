"""Scores of a submission as NAVSIM's evaluation scripts report them: the per-token CSV and its averages.

v1.1 (``pdms``): ``planning/script/run_pdm_score.py`` (and ``run_pdm_score_from_submission.py``)
writes ``pd.DataFrame(rows).to_csv(…)``: the unnamed index, ``token``, ``valid``, the fields of
``PDMResults`` in declaration order and a last row ``average`` = the column means with NaN
skipped, ``valid`` = all rows valid. v2 one-stage (``epdms``,
``run_pdm_score_one_stage.py``): the index, ``token``, ``valid``, the v2 ``PDMResults`` sub-score
fields, ``two_frame_extended_comfort`` and ``score`` (the internal ``pdm_score`` is dropped), last
row ``average_all_frames``. A token that could not be scored has ``valid`` False and empty
(NaN) scores. The headline number is the mean of ``score`` over the valid rows.

Values are written as pandas writes float64 (shortest repr, NaN empty), so ``pd.read_csv(path,
index_col=0)`` reads the same frame NAVSIM's CSV gives. Rows are in token order (NAVSIM's follow
``list(set(tokens))``, i.e. no fixed order).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from clear_data.pdm.versions import MetricVersion


@dataclass(frozen=True)
class NavsimReport:
    """How one metric version's official script names and orders its CSV columns."""

    script: str  # the official script whose CSV this mirrors
    columns: tuple[tuple[str, str], ...]  # (our column, NAVSIM column) in NAVSIM's order
    average_token: str  # token of the averages row

    @property
    def header(self) -> list[str]:
        return ["", "token", "valid"] + [navsim for _, navsim in self.columns]


REPORTS = {
    "pdms": NavsimReport(
        "navsim v1.1 planning/script/run_pdm_score.py",
        (("nc", "no_at_fault_collisions"), ("dac", "drivable_area_compliance"), ("ep", "ego_progress"),
         ("ttc", "time_to_collision_within_bound"), ("comfort", "comfort"), ("ddc", "driving_direction_compliance"),
         ("pdms", "score")),
        "average"),
    "epdms": NavsimReport(
        "navsim v2 planning/script/run_pdm_score_one_stage.py",
        (("nc", "no_at_fault_collisions"), ("dac", "drivable_area_compliance"), ("ddc", "driving_direction_compliance"),
         ("tlc", "traffic_light_compliance"), ("ep", "ego_progress"), ("ttc", "time_to_collision_within_bound"),
         ("lk", "lane_keeping"), ("hc", "history_comfort"), ("ec", "two_frame_extended_comfort"), ("epdms", "score")),
        "average_all_frames"),
}


def navsim_report(version: MetricVersion) -> NavsimReport:
    return REPORTS[version.name]


@dataclass(frozen=True)
class TokenScores:
    """Per-token scores under NAVSIM's column names, rows in token order; every array (M,)."""

    report: NavsimReport
    token: np.ndarray  # (M,) str
    valid: np.ndarray  # (M,) bool
    values: dict[str, np.ndarray]  # NAVSIM column → (M,) float64, NaN where not scored (EC: also where unpaired)
    errors: dict[str, str]  # token → why it was not scored

    def averages(self) -> dict[str, float | None]:
        """The averages row: each column's mean with NaN skipped (None where a column has no value)."""
        return {k: (float(np.nanmean(v)) if np.isfinite(v).any() else None) for k, v in self.values.items()}

    @property
    def score(self) -> float | None:
        """The headline number: mean ``score`` over the valid tokens."""
        values = self.values["score"][self.valid]
        return float(np.mean(values)) if len(values) else None

    def csv(self) -> bytes:
        """The NAVSIM-style CSV (index, token, valid, sub-scores, score; then the averages row)."""
        out = io.StringIO()
        out.write(",".join(self.report.header) + "\n")
        columns = [self.values[navsim] for _, navsim in self.report.columns]
        for i, token in enumerate(self.token):
            out.write(",".join([str(i), _text(token), str(bool(self.valid[i]))] + [_float(c[i]) for c in columns]) + "\n")
        averages = self.averages()
        row = [str(len(self.token)), self.report.average_token, str(bool(self.valid.all()))]
        out.write(",".join(row + [_float(averages[navsim]) for _, navsim in self.report.columns]) + "\n")
        return out.getvalue().encode()


def _float(value) -> str:
    """As pandas' ``to_csv`` writes a float64 cell: repr, NaN empty."""
    return "" if value is None or np.isnan(value) else repr(float(value))


def _text(value: str) -> str:
    value = str(value)
    return '"' + value.replace('"', '""') + '"' if any(c in value for c in ',"\n\r') else value


def token_scores(version: MetricVersion, scores: pa.Table) -> TokenScores:
    """NAVSIM's per-token view of a scores table (``scores_<metric>``, one candidate per scene)."""
    report = navsim_report(version)
    order = np.argsort(np.asarray(scores.column("scene_token").to_pylist(), dtype=str), kind="stable")
    token = np.asarray(scores.column("scene_token").to_pylist(), dtype=object)[order]
    valid = np.asarray(scores.column("valid").to_pylist(), dtype=bool)[order]
    values = {}
    for ours, navsim in report.columns:
        column = scores.column(ours).to_numpy(zero_copy_only=False).astype(np.float64)[order]  # nulls → NaN
        values[navsim] = np.where(valid, column, np.nan)
    errors = {t: e for t, e, ok in zip(scores.column("scene_token").to_pylist(), scores.column("error").to_pylist(),
                                       scores.column("valid").to_pylist()) if not ok}
    return TokenScores(report, token, valid, values, errors)
