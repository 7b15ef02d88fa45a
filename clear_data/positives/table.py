"""Tables ``positives`` and ``positive_sets`` ↔ records, and the reader the pools stage calls.

Row order of a ``positives`` shard: scenes in the order given (the stage sorts by token), each
scene's positives in FPS order followed by its expert row. Every scene of a completed shard has
an expert row, so a scene with no positive still comes back (with P = 0) instead of vanishing.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from clear_data.errors import NoDataError, SchemaError
from clear_data.jobs.stage import Stage
from clear_data.positives.records import SCORE_FIELDS, PositiveSet, ScenePositives
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy, nested, object_array

TABLE = "positives"
SETS_TABLE = "positive_sets"
STAGE = Stage("positives", (TABLE, SETS_TABLE, "failures"), "clear-data positives")
POSITIVE, EXPERT = "positive", "expert"


def positives_table(sets: list[PositiveSet]) -> pa.Table:
    """Rows of one ``positives`` shard (without the split partition column)."""
    counts = np.array([s.kept + 1 for s in sets], dtype=np.int64)  # (S,) positives + expert
    n = int(counts.sum())
    is_expert = np.zeros(n, dtype=bool)
    is_expert[np.cumsum(counts) - 1] = True  # (R,) the last row of every scene
    rank = np.concatenate([np.arange(s.kept + 1, dtype=np.int64) for s in sets]) if sets else np.zeros(0, np.int64)
    poses = np.concatenate([np.concatenate([s.poses, s.expert_poses[None]]) for s in sets]) if sets else np.zeros((0, 8, 3))
    entry = np.concatenate([np.append(s.entry_id, -1) for s in sets]) if sets else np.zeros(0, np.int64)
    distance = np.concatenate([np.append(s.fps_distance, np.nan) for s in sets]) if sets else np.zeros(0)
    maneuver = [m for s in sets for m in [*s.maneuver.tolist(), s.expert_maneuver]]
    feasible = np.concatenate([np.append(np.ones(s.kept, bool), s.expert_feasible) for s in sets]) if sets else np.zeros(0, bool)
    columns = {
        "scene_token": pa.array(np.repeat(object_array([s.scene_token for s in sets]), counts).tolist(), pa.string()),
        "log_name": pa.array(np.repeat(object_array([s.log_name for s in sets]), counts).tolist(), pa.string()),
        "kind": pa.array(np.where(is_expert, EXPERT, POSITIVE).tolist(), pa.string()),
        "fps_rank": pa.array(rank, pa.int64(), mask=is_expert),
        "fps_distance_m": pa.array(distance, pa.float64(), mask=~np.isfinite(distance)),
        "vocabulary_size": pa.array(np.repeat([s.vocabulary_size for s in sets], counts).astype(np.int64), pa.int64()),
        "entry_id": pa.array(entry.astype(np.int64), pa.int64(), mask=is_expert),
        "poses": nested(poses.astype(np.float64), pa.float64()),
        "maneuver": pa.array(maneuver, pa.string()),
        "feasible": pa.array(feasible, pa.bool_()),
        "metric": pa.array(np.repeat(object_array([s.metric for s in sets]), counts).tolist(), pa.string()),
    }
    for name in SCORE_FIELDS:
        values = [np.append(getattr(s.scores, name), getattr(s.expert_scores, name)) for s in sets]
        columns[name] = pa.array(np.concatenate(values) if sets else np.zeros(0), pa.float64())
    return pa.table(columns)


def positive_sets_table(sets: list[PositiveSet]) -> pa.Table:
    """Rows of one ``positive_sets`` shard (without the split partition column)."""
    kept = np.array([s.kept for s in sets], dtype=np.int64)
    feasible = np.array([s.feasible_count for s in sets], dtype=np.int64)
    max_p = np.array([s.max_positives for s in sets], dtype=np.int64)
    rejected = np.array([s.rejected for s in sets], dtype=np.int64).reshape(-1, 4)  # (S, 4)
    cover = np.array([s.cover_radius for s in sets], dtype=np.float64)
    return pa.table({
        "scene_token": pa.array([s.scene_token for s in sets], pa.string()),
        "log_name": pa.array([s.log_name for s in sets], pa.string()),
        "vocabulary_size": pa.array([s.vocabulary_size for s in sets], pa.int64()),
        "max_positives": pa.array(max_p, pa.int64()),
        "feasible": pa.array(feasible, pa.int64()),
        "kept": pa.array(kept, pa.int64()),
        "no_feasible": pa.array(feasible == 0, pa.bool_()),
        "fewer_than_max": pa.array(kept < max_p, pa.bool_()),
        "rejected_nc": pa.array(rejected[:, 0], pa.int64()),
        "rejected_dac": pa.array(rejected[:, 1], pa.int64()),
        "rejected_ddc": pa.array(rejected[:, 2], pa.int64()),
        "rejected_progress": pa.array(rejected[:, 3], pa.int64()),
        "cover_radius_m": pa.array(cover, pa.float64(), mask=~np.isfinite(cover)),
        "expert_feasible": pa.array([s.expert_feasible for s in sets], pa.bool_()),
    })


def scene_positives_from_table(table: pa.Table, where: str = TABLE) -> dict[str, ScenePositives]:
    """Group ``positives`` rows by scene (positives in FPS order); every scene needs its expert row."""
    table = table.take(pc.sort_indices(table, sort_keys=[("scene_token", "ascending"), ("kind", "descending"),
                                                         ("fps_rank", "ascending")]))  # positive < expert
    tokens = np.asarray(table.column("scene_token").to_pylist(), dtype=object)  # (R,)
    kinds = np.asarray(table.column("kind").to_pylist(), dtype=object)  # (R,)
    poses = list_array_to_numpy(table.column("poses"), (8, 3), f"{where}.poses")  # (R, 8, 3)
    entry = table.column("entry_id").to_numpy(zero_copy_only=False)  # (R,) float where null
    maneuver = np.asarray(table.column("maneuver").to_pylist(), dtype=object)
    unknown = set(kinds.tolist()) - {POSITIVE, EXPERT}
    if unknown:
        raise SchemaError(f"{where}: unknown kind {sorted(unknown)} (expected {POSITIVE!r} or {EXPERT!r})")
    out: dict[str, ScenePositives] = {}
    if not len(tokens):
        return out
    starts = np.flatnonzero(np.r_[True, tokens[1:] != tokens[:-1]])  # (S,) first row of each scene
    ends = np.r_[starts[1:], len(tokens)]
    for start, end in zip(starts, ends):  # per scene: slicing only
        token = tokens[start]
        experts = np.flatnonzero(kinds[start:end] == EXPERT) + start
        if len(experts) != 1:
            raise SchemaError(f"{where}: scene {token} has {len(experts)} expert rows, expected 1")
        rows = slice(start, experts[0])
        out[token] = ScenePositives(token, poses[rows].copy(), poses[experts[0]].copy(),
                                    entry[rows].astype(np.int64), maneuver[rows].copy())
    return out


def load_positives(dataset: Dataset, split: str, log: str) -> dict[str, ScenePositives]:
    """Positive sets of every scene of one log (the pools stage reads them shard by shard).

    Scenes that failed (no metric cache) are absent — they are in ``failures`` (stage positives);
    scenes with no feasible entry are present with P = 0. A shard without its marker is refused.
    """
    path = dataset.shard_path(TABLE, log, {"split": split})
    if dataset.marker(STAGE.name, log) is None or not path.is_file():
        raise NoDataError(f"{dataset.root}: no complete positives for log {log!r} (split {split!r}); run `{STAGE.command}`")
    return scene_positives_from_table(dataset.read_shard(TABLE, log, {"split": split}), str(path))
