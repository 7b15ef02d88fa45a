"""The trajectory-space stages' facts and tables: ``vocabulary`` (one partition per size K) and ``pca_basis``."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

from clear_data.errors import NoDataError, SchemaError
from clear_data.jobs.stage import Stage
from clear_data.positives.records import VocabularyEntries
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy, nested
from clear_data.trajectory.imports import ImportedVocabulary
from clear_data.trajectory.maneuvers import ManeuverConfig, classify_maneuvers, maneuver_names
from clear_data.trajectory.pca import PcaBasis, ReconstructionErrors
from clear_data.trajectory.vocabulary import Vocabulary

VOCABULARY = Stage("vocabulary", ("vocabulary",), "clear-data vocabulary")
PCA = Stage("pca", ("pca_basis",), "clear-data pca")
PCA_SHARD = "basis"


def vocabulary_shard(size: int) -> str:
    return f"k{size}"


# -- vocabulary ---------------------------------------------------------------------------------
def vocabulary_table(vocab: Vocabulary, member_speed0: np.ndarray, config: ManeuverConfig) -> tuple[pa.Table, np.ndarray]:
    """Rows of one vocabulary (without the ``size`` partition column) and the entries' maneuver names."""
    k = len(vocab.cluster_size)
    mean_speed0 = np.bincount(vocab.labels, weights=member_speed0, minlength=k) / vocab.cluster_size  # (K,)
    names = maneuver_names(classify_maneuvers(vocab.poses, mean_speed0, config))  # (K,)
    poses = vocab.poses.astype(np.float64)
    return _entries_table(poses, pa.array(vocab.cluster_size.astype(np.int64)), mean_speed0, names, "kmeans", 2, poses), names


def imported_vocabulary_table(vocab: ImportedVocabulary, config: ManeuverConfig) -> tuple[pa.Table, np.ndarray]:
    """Rows of an imported vocabulary (no cluster sizes; the source poses at their own rate kept)."""
    names = maneuver_names(classify_maneuvers(vocab.poses, vocab.speed0, config))  # (K,)
    return _entries_table(vocab.poses, pa.nulls(len(vocab), pa.int64()), vocab.speed0, names, vocab.source,
                          vocab.source_hz, vocab.source_poses), names


def _entries_table(poses, cluster_size: pa.Array, speed0, names, source: str, source_hz: int, source_poses) -> pa.Table:
    k = len(poses)
    return pa.table({
        "entry_id": pa.array(np.arange(k, dtype=np.int64)),
        "poses": nested(poses, pa.float64()),  # (K, 8, 3)
        "cluster_size": cluster_size,
        "mean_speed0": pa.array(np.asarray(speed0, dtype=np.float64)),
        "maneuver": pa.array(names.tolist(), type=pa.string()),
        "source": pa.repeat(pa.scalar(source, pa.string()), k),
        "source_hz": pa.repeat(pa.scalar(source_hz, pa.int64()), k),
        "source_poses": nested(np.asarray(source_poses, dtype=np.float64), pa.float64()),  # (K, 4·hz, 3)
    })


def vocabulary_sizes(dataset: Dataset) -> list[int]:
    """Sizes K of the complete vocabularies, ascending."""
    return sorted(int(m.extra["size"]) for m in dataset.markers(VOCABULARY.name)
                  if dataset.marker(VOCABULARY.name, m.shard) is not None)


def choose_vocabulary_size(dataset: Dataset, size: int | None) -> int:
    """``size`` if that vocabulary exists; None → the largest present."""
    sizes = vocabulary_sizes(dataset)
    if not sizes:
        raise NoDataError(f"{dataset.root}: no vocabulary; run `{VOCABULARY.command}` first")
    if size is None:
        return sizes[-1]
    if size not in sizes:
        raise NoDataError(f"{dataset.root}: no vocabulary of size {size}; have {sizes}")
    return size


def read_vocabulary(dataset: Dataset, size: int) -> VocabularyEntries:
    table = dataset.read("vocabulary", columns=["entry_id", "poses", "maneuver"], filter=ds.field("size") == size)
    if table.num_rows == 0:
        raise NoDataError(f"{dataset.root}: vocabulary of size {size} is empty")
    table = table.take(pc.sort_indices(table, sort_keys=[("entry_id", "ascending")]))
    entry_id = table.column("entry_id").to_numpy().astype(np.int64)
    if len(np.unique(entry_id)) != len(entry_id):
        raise SchemaError(f"{dataset.root}: vocabulary of size {size} repeats entry ids")
    maneuver = np.asarray(table.column("maneuver").to_pylist(), dtype=object)
    poses = list_array_to_numpy(table.column("poses"), (8, 3), "vocabulary.poses")
    return VocabularyEntries(entry_id, poses, maneuver)


def read_source_poses(dataset: Dataset, size: int) -> tuple[np.ndarray, int]:
    """The vocabulary's source poses (K, 4·hz, 3) in entry order, and hz (goal points, hz 0: (K, 1, 3))."""
    table = dataset.read("vocabulary", columns=["entry_id", "source_hz", "source_poses"], filter=ds.field("size") == size)
    if table.num_rows == 0:
        raise NoDataError(f"{dataset.root}: vocabulary of size {size} is empty")
    table = table.take(pc.sort_indices(table, sort_keys=[("entry_id", "ascending")]))
    rates = set(table.column("source_hz").to_pylist())
    if len(rates) != 1:
        raise SchemaError(f"{dataset.root}: vocabulary of size {size} mixes source rates {sorted(rates)}")
    hz = rates.pop()
    rows = 4 * hz if hz else 1
    return list_array_to_numpy(table.column("source_poses"), (rows, 3), "vocabulary.source_poses"), hz


# -- PCA basis ----------------------------------------------------------------------------------
def basis_table(basis: PcaBasis, splits: list[str], variance_target: float | None, n_train: int, n_heldout: int,
                train: ReconstructionErrors, heldout: ReconstructionErrors) -> pa.Table:
    return pa.table({
        "splits": pa.array([splits], type=pa.list_(pa.string())),
        "num_poses": pa.array([basis.num_poses], type=pa.int64()),
        "heading_scale_m": pa.array([basis.heading_scale_m]),
        "variance_target": pa.array([variance_target], type=pa.float64()),
        "n_components": pa.array([basis.n_components], type=pa.int64()),
        "mean": pa.array([basis.mean.tolist()], type=pa.list_(pa.float64())),
        "components": pa.array([basis.components.tolist()], type=pa.list_(pa.list_(pa.float64()))),
        "explained_variance": pa.array([basis.explained_variance.tolist()], type=pa.list_(pa.float64())),
        "explained_variance_ratio": pa.array([basis.explained_variance_ratio.tolist()], type=pa.list_(pa.float64())),
        "n_train": pa.array([n_train], type=pa.int64()),
        "n_heldout": pa.array([n_heldout], type=pa.int64()),
        "train_mean_waypoint_error_m": pa.array([train.mean_waypoint_m]),
        "train_max_waypoint_error_m": pa.array([train.max_waypoint_m]),
        "heldout_mean_waypoint_error_m": pa.array([heldout.mean_waypoint_m]),
        "heldout_max_waypoint_error_m": pa.array([heldout.max_waypoint_m]),
        "heldout_mean_heading_error_deg": pa.array([heldout.mean_heading_deg]),
        "heldout_max_heading_error_deg": pa.array([heldout.max_heading_deg]),
    })


def load_basis(dataset: Dataset) -> PcaBasis:
    """The stored basis, as the generators and the decoder use it."""
    if dataset.marker(PCA.name, PCA_SHARD) is None:
        raise NoDataError(f"{dataset.root}: no pca_basis; run `{PCA.command}` first")
    table = dataset.read("pca_basis")
    if table.num_rows != 1:
        raise NoDataError(f"{dataset.root}: table pca_basis holds {table.num_rows} rows, expected 1 (rerun `{PCA.command}`)")
    t = table.column("num_poses")[0].as_py()

    def vector(name: str) -> np.ndarray:
        return table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)

    return PcaBasis(
        mean=vector("mean"),
        components=list_array_to_numpy(table.column("components").combine_chunks().flatten(), (3 * t,), "pca_basis.components"),
        explained_variance=vector("explained_variance"),
        explained_variance_ratio=vector("explained_variance_ratio"),
        heading_scale_m=table.column("heading_scale_m")[0].as_py(),
        num_poses=t,
    )
