"""Scene batches from the tables: the ``features`` table streamed, each row joined with its scene.

The per-scene small facts (ego vector, command, expert, maneuver, positives) are read once into a
:class:`SceneIndex` (a few kB per scene); the token grids — the bulk — stream from parquet through
:class:`~clear_models.data.loader.ParquetStream` and are joined by token when a batch is formed.
Which scenes train and which validate is the job's choice, by the logs of its role (``clear_data.splits``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pyarrow.dataset as ds
import torch

from clear_data.errors import NoDataError
from clear_data.features.table import GRID_COLUMNS, feature_grids
from clear_data.pools.inputs import ego_vector
from clear_data.positives.table import scene_positives_from_table
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_models.data.batch import DriftTargets, PlannerInputs, SceneBatch
from clear_models.data.loader import ParquetStream
from clear_models.train.batches import StreamBatches

FEATURES = "features"


@dataclass(frozen=True)
class SceneIndex:
    """S scenes in token order."""

    tokens: list[str]
    split: list[str]
    log: list[str]
    ego: np.ndarray  # (S, EGO_DIM) float32
    command: np.ndarray  # (S, 4) float32
    expert: np.ndarray  # (S, 8, 3) float32
    maneuver: np.ndarray  # (S,) int64
    positives: np.ndarray  # (S, P, 8, 3) float32, zero-padded (P = 0 without the positives table)
    positives_mask: np.ndarray  # (S, P) bool

    @cached_property
    def _row_of(self) -> dict[str, int]:
        return {t: i for i, t in enumerate(self.tokens)}

    def rows(self, tokens) -> np.ndarray:
        return np.array([self._row_of[t] for t in tokens], dtype=np.int64)

    def inputs(self, rows: np.ndarray, features: np.ndarray) -> PlannerInputs:
        return PlannerInputs(torch.as_tensor(np.asarray(features, dtype=np.float32)), torch.from_numpy(self.ego[rows]),
                             torch.from_numpy(self.command[rows]))

    def targets(self, rows: np.ndarray) -> DriftTargets:
        return DriftTargets(torch.from_numpy(self.expert[rows]), torch.from_numpy(self.positives[rows]),
                            torch.from_numpy(self.positives_mask[rows]))


def load_scene_index(dataset: Dataset, with_positives: bool = True, max_positives: int = 32) -> SceneIndex:
    if not dataset.has_table("scenes"):
        raise NoDataError(f"{dataset.root}: no scenes; run `clear-data ingest` first")
    table = dataset.read("scenes", columns=["scene_token", "split", "log_name", "ego_velocity", "ego_acceleration",
                                            "history_poses", "driving_command", "future_poses", "maneuver"])
    table = table.sort_by("scene_token")
    n = table.num_rows
    velocity = list_array_to_numpy(table.column("ego_velocity"), (2,), "scenes.ego_velocity")
    acceleration = list_array_to_numpy(table.column("ego_acceleration"), (2,), "scenes.ego_acceleration")
    history = table.column("history_poses").to_pylist()
    ego = np.stack([ego_vector(velocity[i], acceleration[i], np.asarray(history[i])) for i in range(n)]) if n else \
        np.zeros((0, 13), np.float32)
    command = list_array_to_numpy(table.column("driving_command"), (4,), "scenes.driving_command").astype(np.float32)
    expert = list_array_to_numpy(table.column("future_poses"), (8, 3), "scenes.future_poses").astype(np.float32)
    codes = {name: i for i, name in enumerate(MANEUVER_NAMES)}
    maneuver = np.array([codes[m] for m in table.column("maneuver").to_pylist()], dtype=np.int64)
    tokens = table.column("scene_token").to_pylist()
    p = max_positives if with_positives else 0
    positives, mask = np.zeros((n, p, 8, 3), np.float32), np.zeros((n, p), bool)
    if with_positives:
        if not dataset.has_table("positives"):
            raise NoDataError(f"{dataset.root}: no positives table; run `clear-data positives` first")
        sets = scene_positives_from_table(dataset.read("positives"))
        for i, token in enumerate(tokens):
            if token in sets:
                kept = sets[token].poses[:p]
                positives[i, :len(kept)] = kept
                mask[i, :len(kept)] = True
    return SceneIndex(tokens, table.column("split").to_pylist(), table.column("log_name").to_pylist(), ego, command,
                      expert, maneuver, positives, mask)


def feature_tokens(dataset: Dataset, encoder: str) -> set[str]:
    """Scene tokens that have features of ``encoder``."""
    if not dataset.has_table(FEATURES):
        raise NoDataError(f"{dataset.root}: no features table; run `clear-data features --encoder {encoder}` first")
    table = dataset.scan(FEATURES).to_table(columns=["scene_token"], filter=ds.field("encoder") == encoder)
    if not table.num_rows:
        raise NoDataError(f"{dataset.root}: no {encoder} features; run `clear-data features --encoder {encoder}` first")
    return set(table.column("scene_token").to_pylist())


def scene_batches(dataset: Dataset, index: SceneIndex, encoder: str, tokens: list[str], batch_size: int, seed: int,
                  shuffle: bool = True, rank: int = 0, world_size: int = 1, shuffle_buffer: int = 512) -> StreamBatches:
    """Batches of ``tokens``' scenes (features streamed, the rest from ``index``), resumable."""
    filter = (ds.field("encoder") == encoder) & ds.field("scene_token").isin(sorted(tokens))
    stream = ParquetStream(dataset.scan(FEATURES), columns=["scene_token", "tokens"], filter=filter, seed=seed,
                           shuffle=shuffle, shuffle_buffer=shuffle_buffer, rank=rank, world_size=world_size)
    with_targets = index.positives.shape[1] > 0

    def to_batch(rows: dict) -> SceneBatch:
        picked = index.rows(rows["scene_token"])
        return SceneBatch(list(rows["scene_token"]), index.inputs(picked, rows["tokens"]),
                          index.targets(picked) if with_targets else None, torch.from_numpy(index.maneuver[picked]),
                          rows["_position"])

    # every rank must take the same number of steps: a rank's share of row groups may fall short of an even split
    # by up to one row group
    slack = max((u.num_rows for u in stream.units), default=0) if world_size > 1 else 0
    return StreamBatches(stream, batch_size, to_batch, length=max(len(tokens) // world_size - slack, 0) // batch_size)


def features_of(dataset: Dataset, encoder: str, tokens: list[str]) -> np.ndarray:
    """(len(tokens), T, D) float16 token grids of the given scenes, in that order (evaluation, figures)."""
    grids = feature_grids(dataset.scan(FEATURES).to_table(
        columns=GRID_COLUMNS, filter=(ds.field("encoder") == encoder) & ds.field("scene_token").isin(tokens)))
    missing = sorted(set(tokens) - set(grids))
    if missing:
        raise NoDataError(f"{dataset.root}: no {encoder} features for scenes {missing[:3]}")
    return np.stack([grids[tok] for tok in tokens])
