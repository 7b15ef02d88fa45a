"""Expert futures of the ``scenes`` table as arrays, the input of the vocabulary and PCA stages.

Rows come back sorted by ``scene_token`` so results do not depend on how ingest sharded the logs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow.compute as pc
import pyarrow.dataset as ds

from clear_data.errors import NoDataError
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy


@dataclass(frozen=True)
class ExpertFutures:
    """scene_token (N,) str; split (N,) str; poses (N, T, 3) ego frame; speed0 (N,) m/s."""

    scene_token: np.ndarray
    split: np.ndarray
    poses: np.ndarray
    speed0: np.ndarray

    def __len__(self) -> int:
        return len(self.scene_token)

    def take(self, mask) -> "ExpertFutures":
        return ExpertFutures(self.scene_token[mask], self.split[mask], self.poses[mask], self.speed0[mask])


def read_expert_futures(dataset: Dataset, splits: tuple[str, ...] | None = None, num_poses: int = 8,
                        logs: list[str] | None = None) -> ExpertFutures:
    """``future_poses`` and initial speed of every scene of ``splits`` (None = all NAVSIM splits) and ``logs``
    (None = all logs)."""
    scan = dataset.scan("scenes")
    filt = None if splits is None else ds.field("split").isin(list(splits))
    if logs is not None:
        by_log = ds.field("log_name").isin(list(logs))
        filt = by_log if filt is None else filt & by_log
    table = scan.to_table(columns=["scene_token", "split", "future_poses", "ego_velocity"], filter=filt)
    if table.num_rows == 0:
        raise NoDataError(f"{dataset.root}: no scenes in splits {list(splits) if splits else 'any'}"
                          + (f" of the {len(logs)} logs asked for" if logs is not None else ""))
    table = table.take(pc.sort_indices(table, sort_keys=[("scene_token", "ascending"), ("split", "ascending")]))
    poses = list_array_to_numpy(table.column("future_poses"), (num_poses, 3), "scenes.future_poses")
    velocity = list_array_to_numpy(table.column("ego_velocity"), (2,), "scenes.ego_velocity")
    return ExpertFutures(
        np.asarray(table.column("scene_token").to_pylist(), dtype=object),
        np.asarray(table.column("split").to_pylist(), dtype=object),
        poses,
        np.hypot(velocity[:, 0], velocity[:, 1]),
    )


def read_log_experts(dataset: Dataset, split: str, log: str) -> dict[str, tuple[np.ndarray, str]]:
    """scene_token → (expert future (8, 3), maneuver) of one log's scenes."""
    table = dataset.read_shard("scenes", log, {"split": split}, columns=["scene_token", "future_poses", "maneuver"])
    poses = list_array_to_numpy(table.column("future_poses"), (8, 3), "scenes.future_poses")  # (S, 8, 3)
    tokens = table.column("scene_token").to_pylist()
    maneuvers = table.column("maneuver").to_pylist()
    return {t: (poses[i], m) for i, (t, m) in enumerate(zip(tokens, maneuvers))}
