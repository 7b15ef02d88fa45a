"""What the positives stage reads: one vocabulary partition and a log's expert futures."""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow.compute as pc
import pyarrow.dataset as ds

from clear_data.errors import NoDataError, SchemaError
from clear_data.positives.records import VocabularyEntries
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy

VOCABULARY = "vocabulary"


def vocabulary_sizes(dataset: Dataset) -> list[int]:
    """Sizes K of the vocabulary partitions present, ascending."""
    sizes = set()
    for path in dataset.files(VOCABULARY):
        key, _, value = path.parent.name.partition("=")
        if key == "size":
            sizes.add(int(value))
    return sorted(sizes)


def choose_vocabulary_size(dataset: Dataset, size: int | None) -> int:
    """``size`` if that partition exists; None → the largest present."""
    sizes = vocabulary_sizes(dataset)
    if not sizes:
        raise NoDataError(f"{dataset.root}: no vocabulary; run `clear-data vocabulary` first")
    if size is None:
        return sizes[-1]
    if size not in sizes:
        raise NoDataError(f"{dataset.root}: no vocabulary of size {size}; have {sizes}")
    return size


def read_vocabulary(dataset: Dataset, size: int) -> VocabularyEntries:
    table = dataset.read(VOCABULARY, columns=["entry_id", "poses", "maneuver"], filter=ds.field("size") == size)
    if table.num_rows == 0:
        raise NoDataError(f"{dataset.root}: vocabulary of size {size} is empty")
    table = table.take(pc.sort_indices(table, sort_keys=[("entry_id", "ascending")]))
    entry_id = table.column("entry_id").to_numpy().astype(np.int64)
    if len(np.unique(entry_id)) != len(entry_id):
        raise SchemaError(f"{dataset.root}: vocabulary of size {size} repeats entry ids")
    maneuver = np.asarray(table.column("maneuver").to_pylist(), dtype=object)
    poses = list_array_to_numpy(table.column("poses"), (8, 3), "vocabulary.poses")
    return VocabularyEntries(entry_id, poses, maneuver)


def vocabulary_digest(vocabulary: VocabularyEntries) -> str:
    """Content hash: a rebuilt vocabulary of the same K makes earlier positives stale."""
    digest = hashlib.sha256(np.ascontiguousarray(vocabulary.entry_id, np.int64).tobytes())
    digest.update(np.ascontiguousarray(vocabulary.poses, np.float64).tobytes())
    digest.update("\0".join(vocabulary.maneuver.tolist()).encode())
    return digest.hexdigest()


def read_log_experts(dataset: Dataset, split: str, log: str) -> dict[str, tuple[np.ndarray, str]]:
    """scene_token → (expert future (8, 3), maneuver) of one log's scenes."""
    table = dataset.read_shard("scenes", log, {"split": split}, columns=["scene_token", "future_poses", "maneuver"])
    poses = list_array_to_numpy(table.column("future_poses"), (8, 3), "scenes.future_poses")  # (S, 8, 3)
    tokens = table.column("scene_token").to_pylist()
    maneuvers = table.column("maneuver").to_pylist()
    return {t: (poses[i], m) for i, (t, m) in enumerate(zip(tokens, maneuvers))}
