"""PCA stage: fit the frozen trajectory basis on expert futures → one-row table ``pca_basis``.

Held-out scenes are chosen by a hash of their token (``heldout_fraction`` of them), so the split
is stable across reruns, machines and sharding; the basis never sees them and their
reconstruction errors are stored beside it.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.errors import NoDataError, ShapeError
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.trajectory.experts import read_expert_futures
from clear_data.trajectory.pca import (
    DEFAULT_HEADING_SCALE_M,
    PcaBasis,
    ReconstructionErrors,
    fit_pca,
    reconstruction_errors,
)

TABLE = "pca_basis"
SHARD = "basis"


@dataclass(frozen=True)
class PcaConfig:
    dataset: Path
    splits: tuple[str, ...] | None = None  # scenes splits to fit on; None = all
    variance_target: float = 0.995
    n_components: int | None = None  # fixed count; overrides variance_target
    heading_scale_m: float = DEFAULT_HEADING_SCALE_M
    heldout_fraction: float = 0.1


@dataclass(frozen=True)
class PcaSummary:
    n_components: int
    explained: float
    n_train: int
    n_heldout: int
    train: ReconstructionErrors
    heldout: ReconstructionErrors
    seconds: float

    def render(self) -> str:
        h, t = self.heldout, self.train
        return (f"pca: {self.n_components} components explain {100 * self.explained:.3f}% of the variance "
                f"({self.n_train} train / {self.n_heldout} held-out scenes, {self.seconds:.1f} s)\n"
                f"  held-out waypoint error mean {h.mean_waypoint_m:.3f} m, max {h.max_waypoint_m:.3f} m; "
                f"heading mean {h.mean_heading_deg:.2f}°, max {h.max_heading_deg:.2f}°\n"
                f"  train waypoint error mean {t.mean_waypoint_m:.3f} m, max {t.max_waypoint_m:.3f} m")


def heldout_mask(tokens, fraction: float) -> np.ndarray:
    """(N,) bool: a scene is held out when the first 8 bytes of sha256(token) fall below ``fraction``."""
    if not 0.0 <= fraction < 1.0:
        raise ShapeError(f"pca: heldout_fraction must be in [0, 1), got {fraction}")
    digests = np.array([int.from_bytes(hashlib.sha256(str(t).encode()).digest()[:8], "big") for t in tokens], dtype=np.uint64)
    return digests < np.uint64(int(fraction * 2**64)) if len(tokens) else np.zeros(0, dtype=bool)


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
    """The stored basis, as the decoder will use it."""
    table = dataset.read(TABLE)
    if table.num_rows != 1:
        raise NoDataError(f"{dataset.root}: table {TABLE!r} holds {table.num_rows} rows, expected 1 (rerun `clear-data pca`)")
    t = table.column("num_poses")[0].as_py()
    d = 3 * t

    def vector(name: str) -> np.ndarray:
        return table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)

    return PcaBasis(
        mean=vector("mean"),
        components=list_array_to_numpy(table.column("components").combine_chunks().flatten(), (d,), "pca_basis.components"),
        explained_variance=vector("explained_variance"),
        explained_variance_ratio=vector("explained_variance_ratio"),
        heading_scale_m=table.column("heading_scale_m")[0].as_py(),
        num_poses=t,
    )


def run(config: PcaConfig) -> PcaSummary:
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    experts = read_expert_futures(dataset, config.splits)
    held = heldout_mask(experts.scene_token, config.heldout_fraction)
    train, test = experts.take(~held), experts.take(held)
    if len(train) < 2:
        raise NoDataError(f"pca: {len(train)} training scenes after holding out {len(test)}; need at least 2")
    target = None if config.n_components is not None else config.variance_target
    basis = fit_pca(train.poses, variance_target=target, n_components=config.n_components, heading_scale_m=config.heading_scale_m)
    train_err = reconstruction_errors(train.poses, basis)
    test_err = reconstruction_errors(test.poses, basis)
    splits = sorted(set(experts.split.tolist()))
    table = basis_table(basis, splits, target, len(train), len(test), train_err, test_err)
    file = dataset.write_shard(TABLE, table, SHARD)
    record = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items() if k != "dataset"}
    record.update(n_components=basis.n_components, n_train=len(train), n_heldout=len(test), file=file.path, sha256=file.sha256)
    dataset.update_manifest("pca", record)
    return PcaSummary(basis.n_components, float(basis.explained_variance_ratio.sum()), len(train), len(test),
                      train_err, test_err, time.perf_counter() - start)
