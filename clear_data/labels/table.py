"""Rows of the ``vocabulary_scores`` table (one per scene, (K,) list columns) and reading them back.

One row per scene keeps the table at navtrain × 1 rows instead of navtrain × K: the K values of
a sub-score sit next to each other, so discrete sub-scores compress to almost nothing and a
reader takes a scene's labels without a group-by. Sub-scores a metric does not have are null.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from clear_data.errors import SchemaError
from clear_data.jobs.stage import Stage
from clear_data.labels.score import EntryScores
from clear_data.labels.settings import LabelSettings
from clear_data.tables.codecs import list_array_to_numpy, nested

TABLE = "vocabulary_scores"
STAGE = Stage("score_vocabulary", (TABLE, "failures"), "clear-data score-vocabulary")
SCORE_COLUMNS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "comfort", "lk", "hc", "ec")  # schema order
LIST_COLUMNS = ("progress_m",) + SCORE_COLUMNS + ("score", "goal_dac")


def shard_name(log: str, setting: str) -> str:
    """A log's shard of one setting (markers of several settings of one log coexist)."""
    return f"{log}__{setting}"


def _strings(value: str, n: int) -> pa.Array:
    return pa.repeat(pa.scalar(value, pa.string()), n)


def scores_table(scenes: Sequence[EntryScores], log_name: str, settings: LabelSettings, vocabulary_size: int,
                 vocabulary_digest: str, scored_hz: int = 2) -> pa.Table:
    """Rows of one part file (without the split and setting partition columns)."""
    version = settings.version
    z, k = len(scenes), vocabulary_size

    def stacked(get) -> pa.Array:
        values = np.stack([np.asarray(get(s), dtype=np.float64) for s in scenes]) if z else np.zeros((0, k))
        if values.shape != (z, k):
            raise SchemaError(f"{TABLE}: expected ({z}, {k}) values, got {values.shape}")
        return nested(values, pa.float64())  # (Z, K)

    data = {
        "scene_token": pa.array([s.scene_token for s in scenes], pa.string()),
        "log_name": _strings(log_name, z),
        "metric": _strings(version.name, z),
        "progress_mode": _strings(settings.progress_mode, z),
        "human_filter": pa.repeat(pa.scalar(settings.filter_on, pa.bool_()), z),
        "ec_mode": _strings(settings.ec, z),
        "rule": _strings(settings.rule, z),
        "scored_hz": pa.repeat(pa.scalar(scored_hz, pa.int64()), z),
        "vocabulary_size": pa.repeat(pa.scalar(k, pa.int64()), z),
        "vocabulary": _strings(vocabulary_digest, z),
        "human_filter_applied": pa.array([s.human_filter_applied for s in scenes], pa.bool_()),
        "human_failed": pa.array([list(s.human_failed) for s in scenes], pa.list_(pa.string())),
        "ec_previous_scene": pa.array([s.ec_previous_scene for s in scenes], pa.string()),
        "reference_progress_m": pa.array([s.reference_masked_progress for s in scenes], pa.float64()),
        "progress_m": stacked(lambda s: s.progress_m),
    }
    for name in SCORE_COLUMNS:
        data[name] = stacked(lambda s, n=name: s.values[n]) if name in version.columns else pa.nulls(z, pa.list_(pa.float64()))
    data["score"] = stacked(lambda s: s.values[version.name])
    data["goal_dac"] = stacked(lambda s: s.goal_dac)
    return pa.table(data)


@dataclass(frozen=True)
class SceneLabels:
    """One row read back: the scene, its setting facts and every list column as (K,) float64."""

    scene_token: str
    split: str
    metric: str
    progress_mode: str
    values: dict[str, np.ndarray]  # LIST_COLUMNS present in the row (null columns left out)


def read_rows(table: pa.Table, split: str) -> Iterator[SceneLabels]:
    """The rows of one part file (as read, partition columns absent), in file order."""
    if table.num_rows == 0:
        return
    k = int(table.column("vocabulary_size")[0].as_py())
    columns = {}
    for name in LIST_COLUMNS:
        column = table.column(name)
        if column.null_count == table.num_rows:
            continue
        if column.null_count:
            raise SchemaError(f"{TABLE}.{name}: some rows null, some not, in one part file")
        columns[name] = list_array_to_numpy(column, (k,), f"{TABLE}.{name}")  # (Z, K)
    tokens = table.column("scene_token").to_pylist()
    metrics = table.column("metric").to_pylist()
    modes = table.column("progress_mode").to_pylist()
    for i, token in enumerate(tokens):
        yield SceneLabels(token, split, metrics[i], modes[i], {n: v[i] for n, v in columns.items()})
