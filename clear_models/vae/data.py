"""The VAE's trajectories from the tables: expert futures, positives and vocabulary entries, with maneuvers.

The paper pre-trains on ~130k trajectories; a dataset gives the experts (``scenes``) and positives
(``positives``, when the stage ran) of its generative logs, and every vocabulary present (k-means
vocabularies are fitted on those logs too). The held-out figures are measured on the validation
logs' expert futures (``clear_data.splits``), the distribution the drift will meet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow.dataset as ds

from clear_data.errors import NoDataError
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.trajectory.maneuvers import MANEUVER_NAMES

SOURCES = ("expert", "positive", "vocabulary")


@dataclass(frozen=True)
class Trajectories:
    poses: np.ndarray  # (N, 8, 3) float32, ego frame
    maneuver: np.ndarray  # (N,) int64 codes of MANEUVER_NAMES
    source: np.ndarray  # (N,) int64 index into SOURCES

    def __len__(self) -> int:
        return len(self.poses)

    def counts(self) -> dict[str, int]:
        return {name: int((self.source == i).sum()) for i, name in enumerate(SOURCES)}


@dataclass(frozen=True)
class TrajectoryCorpus:
    train: Trajectories
    heldout: Trajectories  # held-out scenes' expert futures


def _codes(names) -> np.ndarray:
    index = {n: i for i, n in enumerate(MANEUVER_NAMES)}
    return np.array([index[n] for n in names], dtype=np.int64)


def _rows(table, where: str):
    tokens = table.column("scene_token").to_pylist() if "scene_token" in table.column_names else None
    poses = list_array_to_numpy(table.column(next(c for c in ("future_poses", "poses") if c in table.column_names)),
                                (8, 3), where)
    return tokens, poses.astype(np.float32), _codes(table.column("maneuver").to_pylist())


def _join(parts: list[tuple[np.ndarray, np.ndarray, int]]) -> Trajectories:
    if not parts:
        return Trajectories(np.zeros((0, 8, 3), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64))
    return Trajectories(np.concatenate([p for p, _, _ in parts]), np.concatenate([m for _, m, _ in parts]),
                        np.concatenate([np.full(len(p), s, np.int64) for p, _, s in parts]))


def load_corpus(dataset: Dataset, train_logs: list[str], validation_logs: list[str], use_positives: bool = True,
                use_vocabulary: bool = True) -> TrajectoryCorpus:
    """Rows in a fixed order (scenes by token, positives by scene then rank, vocabularies by size and id)."""
    if not dataset.has_table("scenes"):
        raise NoDataError(f"{dataset.root}: no scenes; run `clear-data ingest` first")
    scenes = dataset.read("scenes", columns=["scene_token", "log_name", "future_poses", "maneuver"])
    scenes = scenes.sort_by("scene_token")
    tokens, poses, codes = _rows(scenes, "scenes.future_poses")
    logs = scenes.column("log_name").to_pylist()
    fit, held = _in(logs, train_logs), _in(logs, validation_logs)
    train = [(poses[fit], codes[fit], 0)]
    heldout = [(poses[held], codes[held], 0)]
    if use_positives and dataset.has_table("positives"):
        table = dataset.read("positives", columns=["scene_token", "log_name", "kind", "fps_rank", "poses", "maneuver"],
                             filter=(ds.field("kind") == "positive") & ds.field("log_name").isin(list(train_logs)))
        table = table.sort_by([("scene_token", "ascending"), ("fps_rank", "ascending")])
        _, p_poses, p_codes = _rows(table, "positives.poses")
        train.append((p_poses, p_codes, 1))
    if use_vocabulary and dataset.has_table("vocabulary"):
        table = dataset.read("vocabulary", columns=["size", "entry_id", "poses", "maneuver"]).sort_by(
            [("size", "ascending"), ("entry_id", "ascending")])
        _, v_poses, v_codes = _rows(table, "vocabulary.poses")
        train.append((v_poses, v_codes, 2))
    corpus = TrajectoryCorpus(_join(train), _join(heldout))
    if not len(corpus.train) or not len(corpus.heldout):
        raise NoDataError(f"{dataset.root}: {len(corpus.train)} training trajectories ({len(train_logs)} generative logs) and "
                          f"{len(corpus.heldout)} validation experts ({len(validation_logs)} logs); need both")
    return corpus


def _in(logs: list[str], keep: list[str]) -> np.ndarray:
    keep = set(keep)
    return np.fromiter((log in keep for log in logs), bool, count=len(logs))
