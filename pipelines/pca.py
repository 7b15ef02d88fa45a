"""PCA stage: fit the frozen trajectory basis on expert futures → one-row table ``pca_basis``.

The basis is fitted on the generative logs (``clear_data.splits``) and its reconstruction errors
are measured on the validation logs, which it never sees; both are stored beside it. Its inputs
are those logs (of the chosen NAVSIM splits) and the splits fingerprint.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.splits import read_splits
from clear_data.tables import Dataset, digest_json
from clear_data.trajectory.experts import read_expert_futures
from clear_data.trajectory.pca import DEFAULT_HEADING_SCALE_M, ReconstructionErrors, fit_pca, reconstruction_errors
from clear_data.trajectory.tables import PCA, PCA_SHARD, basis_table


@dataclass(frozen=True)
class PcaConfig:
    dataset: Path
    splits: tuple[str, ...] | None = None  # scenes splits to fit on; None = all
    variance_target: float = 0.995
    n_components: int | None = None  # fixed count; overrides variance_target
    heading_scale_m: float = DEFAULT_HEADING_SCALE_M

    def __post_init__(self) -> None:
        if not 0.0 < self.variance_target <= 1.0:
            raise ConfigError(f"--variance-target must be in (0, 1], got {self.variance_target}")
        if self.n_components is not None and self.n_components < 1:
            raise ConfigError(f"--components must be >= 1, got {self.n_components}")


@dataclass(frozen=True)
class PcaSummary:
    n_components: int
    explained: float
    n_train: int
    n_heldout: int
    train: ReconstructionErrors | None
    heldout: ReconstructionErrors | None
    seconds: float

    def render(self) -> str:
        h, t = self.heldout, self.train
        if h is None:
            return f"pca: {self.n_components} components already fitted for these inputs"
        return (f"pca: {self.n_components} components explain {100 * self.explained:.3f}% of the variance "
                f"({self.n_train} generative / {self.n_heldout} validation scenes, {self.seconds:.1f} s)\n"
                f"  validation waypoint error mean {h.mean_waypoint_m:.3f} m, max {h.max_waypoint_m:.3f} m; "
                f"heading mean {h.mean_heading_deg:.2f}°, max {h.max_heading_deg:.2f}°\n"
                f"  train waypoint error mean {t.mean_waypoint_m:.3f} m, max {t.max_waypoint_m:.3f} m")


def run(config: PcaConfig) -> PcaSummary:
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    roles = read_splits(dataset)
    fit_on, measure_on = set(roles.require(dataset.root, "generative")), set(roles.require(dataset.root, "validation"))
    logs = {log: split for log, (split, _) in log_shards(dataset).items()
            if (config.splits is None or split in config.splits) and log in fit_on | measure_on}
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested generative logs{' in splits ' + str(list(config.splits)) if config.splits else ''}; "
                          f"run `{INGEST.command}` first")
    inputs = {"config": digest_json({**asdict(config), "dataset": None}), "splits": roles.fingerprint, "code": __version__}
    for log in sorted(logs):
        inputs.update(dataset.upstream(INGEST.name, log, INGEST.command))
    if dataset.is_current(PCA.name, PCA_SHARD, inputs):
        marker = dataset.marker(PCA.name, PCA_SHARD)
        return PcaSummary(marker.extra["n_components"], marker.extra["explained"], marker.extra["n_train"],
                          marker.extra["n_heldout"], None, None, 0.0)
    train = read_expert_futures(dataset, config.splits, logs=sorted(fit_on & set(logs)))
    test = read_expert_futures(dataset, config.splits, logs=sorted(measure_on & set(logs)))
    if len(train) < 2:
        raise NoDataError(f"pca: {len(train)} scenes in the generative logs; need at least 2")
    target = None if config.n_components is not None else config.variance_target
    basis = fit_pca(train.poses, variance_target=target, n_components=config.n_components, heading_scale_m=config.heading_scale_m)
    train_err = reconstruction_errors(train.poses, basis)
    test_err = reconstruction_errors(test.poses, basis)
    splits = sorted(set(train.split.tolist()))
    writer = dataset.begin(PCA.name, PCA_SHARD)
    writer.write("pca_basis", basis_table(basis, splits, target, len(train), len(test), train_err, test_err), name=PCA_SHARD)
    explained = float(basis.explained_variance_ratio.sum())
    writer.commit(inputs, {"n_components": basis.n_components, "explained": explained, "n_train": len(train),
                           "n_heldout": len(test), "splits": roles.fingerprint})
    dataset.update_manifest(PCA.name, {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()
                                       if k != "dataset"} | {"n_components": basis.n_components})
    return PcaSummary(basis.n_components, explained, len(train), len(test), train_err, test_err, time.perf_counter() - start)
