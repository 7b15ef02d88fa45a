"""PCA stage: fit the frozen trajectory basis on expert futures → one-row table ``pca_basis``.

Held-out scenes are chosen by a hash of their token (``heldout_fraction`` of them), so the split
is stable across reruns, machines and sharding; the basis never sees them and their
reconstruction errors are stored beside it. Its inputs are every ingested log of the splits.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.tables import Dataset, digest_json
from clear_data.tables.splits import heldout_mask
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
    heldout_fraction: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 < self.variance_target <= 1.0:
            raise ConfigError(f"--variance-target must be in (0, 1], got {self.variance_target}")
        if self.n_components is not None and self.n_components < 1:
            raise ConfigError(f"--components must be >= 1, got {self.n_components}")
        if not 0.0 <= self.heldout_fraction < 1.0:
            raise ConfigError(f"--heldout-fraction must be in [0, 1), got {self.heldout_fraction}")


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
                f"({self.n_train} train / {self.n_heldout} held-out scenes, {self.seconds:.1f} s)\n"
                f"  held-out waypoint error mean {h.mean_waypoint_m:.3f} m, max {h.max_waypoint_m:.3f} m; "
                f"heading mean {h.mean_heading_deg:.2f}°, max {h.max_heading_deg:.2f}°\n"
                f"  train waypoint error mean {t.mean_waypoint_m:.3f} m, max {t.max_waypoint_m:.3f} m")


def run(config: PcaConfig) -> PcaSummary:
    start = time.perf_counter()
    dataset = Dataset(config.dataset)
    logs = {log: split for log, (split, _) in log_shards(dataset).items() if config.splits is None or split in config.splits}
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested scenes{' in splits ' + str(list(config.splits)) if config.splits else ''}; "
                          f"run `{INGEST.command}` first")
    inputs = {"config": digest_json({**asdict(config), "dataset": None}), "code": __version__}
    for log in sorted(logs):
        inputs.update(dataset.upstream(INGEST.name, log, INGEST.command))
    if dataset.is_current(PCA.name, PCA_SHARD, inputs):
        marker = dataset.marker(PCA.name, PCA_SHARD)
        return PcaSummary(marker.extra["n_components"], marker.extra["explained"], marker.extra["n_train"],
                          marker.extra["n_heldout"], None, None, 0.0)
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
    writer = dataset.begin(PCA.name, PCA_SHARD)
    writer.write("pca_basis", basis_table(basis, splits, target, len(train), len(test), train_err, test_err), name=PCA_SHARD)
    explained = float(basis.explained_variance_ratio.sum())
    writer.commit(inputs, {"n_components": basis.n_components, "explained": explained, "n_train": len(train),
                           "n_heldout": len(test)})
    dataset.update_manifest(PCA.name, {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()
                                       if k != "dataset"} | {"n_components": basis.n_components})
    return PcaSummary(basis.n_components, explained, len(train), len(test), train_err, test_err, time.perf_counter() - start)
