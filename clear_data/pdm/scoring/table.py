"""Scores of candidates read from a file → the ``scores_pdms`` / ``scores_epdms`` output table.

Rows come back sorted by (scene_token, candidate_id); a candidate whose scene could not be scored
keeps its row with ``valid`` false, null scores and the error that stopped it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import pyarrow as pa

from clear_data.pdm.scoring.candidates import Candidates
from clear_data.pdm.scoring.evaluate import CandidateScores
from clear_data.pdm.versions import MetricVersion
from clear_data.tables.codecs import step_column
from clear_data.tables.schema import load_schema


def scores_table(version: MetricVersion, candidates: Candidates, results: Iterable[tuple[np.ndarray, CandidateScores]],
                 errors: Mapping[str, str], where: str) -> pa.Table:
    """``results``: (rows of ``candidates``, their scores) per scored scene; ``errors``: scene → why it was not."""
    m = len(candidates)
    floats = {k: np.full(m, np.nan) for k in version.columns + ("progress_m",)}
    steps = {k: np.full(m, -1, dtype=np.int64) for k, t in version.provenance if t == pa.int64()}
    tokens = {k: np.full(m, "", dtype=object) for k, t in version.provenance if t == pa.string()}
    valid = np.zeros(m, dtype=bool)
    for rows, scores in results:
        for group in (floats, steps, tokens):
            for k in group:
                group[k][rows] = scores[k]
        valid[rows] = True
    order = np.lexsort((candidates.candidate_id, candidates.scene_token.astype(str)))
    data = {"scene_token": pa.array(candidates.scene_token[order].tolist(), pa.string()),
            "candidate_id": pa.array(candidates.candidate_id[order], pa.int64())}
    for k in version.columns:
        data[k] = pa.array(floats[k][order], pa.float64(), mask=~valid[order])  # ec: NaN when absent (NAVSIM)
    for k, dtype in version.provenance:
        if k in steps:
            data[k] = step_column(steps[k][order])
        elif k in tokens:
            data[k] = pa.array([t or None for t in tokens[k][order]], pa.string())
        else:
            data[k] = pa.array(floats[k][order], pa.float64(), mask=~valid[order])
    data["metric_version"] = pa.array([version.name] * m, pa.string())
    data["valid"] = pa.array(valid[order], pa.bool_())
    data["error"] = pa.array([errors.get(t) for t in candidates.scene_token[order]], pa.string())
    return load_schema(version.output_schema).conform(pa.table(data), where)
