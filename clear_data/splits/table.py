"""The ``splits`` table: one row per (log, role), written by ``clear-data split``, read by every job that
trains or measures.

:class:`Splits` is what the jobs hold: the logs of each role, whether roles share logs, and a
fingerprint of the assignment that every run directory records (``run.json`` ``data.splits``) and
that ``plan``, ``report`` and the ``clear-decoder`` generator compare before they combine models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs.stage import Stage
from clear_data.splits.roles import ROLES
from clear_data.tables import Dataset, digest_json

TABLE = "splits"
SPLIT = Stage("split", (TABLE,), "clear-data split")
SHARD = "roles"


@dataclass(frozen=True)
class Splits:
    roles: dict[str, tuple[str, ...]]  # role → sorted log names (every role of ROLES, possibly empty)

    @property
    def fingerprint(self) -> str:
        """sha256 of the assignment alone (not of the file): the id a run records."""
        return digest_json(sorted((log, role) for role, logs in self.roles.items() for log in logs))

    @property
    def shared(self) -> bool:
        """Some log has more than one role: figures on such a split are partly in-sample."""
        logs = [log for v in self.roles.values() for log in v]
        return len(logs) != len(set(logs))

    def logs(self, *roles: str) -> list[str]:
        """Sorted logs of the given roles (one role: the job's own; several: their union)."""
        for role in roles:
            if role not in ROLES:
                raise ConfigError(f"unknown role {role!r}; roles are {', '.join(ROLES)}")
        return sorted({log for role in roles for log in self.roles[role]})

    def require(self, root, *roles: str) -> list[str]:
        """:meth:`logs`, refusing a role with no logs by name."""
        empty = [r for r in roles if not self.roles.get(r)]
        if empty:
            raise NoDataError(f"{root}: the splits table gives role(s) {', '.join(empty)} no logs; rerun `{SPLIT.command}` "
                              "with a fraction or logs for them")
        return self.logs(*roles)

    def mask(self, logs, *roles: str) -> np.ndarray:
        """(N,) bool: which of ``logs`` (one per row, e.g. a scene's log) belong to ``roles``."""
        keep = set(self.logs(*roles))
        return np.fromiter((log in keep for log in logs), bool, count=len(logs))

    def data(self, role: str, trained_on: list[str] | None = None) -> dict:
        """The ``data`` entry of a run's ``run.json``: what it was fitted on and validated on, under which split."""
        return {"splits": self.fingerprint, "role": role, "shared": self.shared,
                "logs": sorted(trained_on) if trained_on is not None else self.logs(role),
                "validation_logs": self.logs("validation")}


def check_fitted(dataset: Dataset, splits: Splits, stage: Stage, shard: str) -> None:
    """Refuse a table fitted across logs (k-means vocabulary, PCA basis) under another split than ``splits``."""
    marker = dataset.marker(stage.name, shard)
    if marker is None:
        raise NoDataError(f"{dataset.root}: {stage.name} {shard} is not complete; run `{stage.command}` first")
    if marker.extra.get("source", "kmeans") != "kmeans":
        return  # an imported vocabulary: fitted elsewhere, on none of these logs
    if marker.extra.get("splits") != splits.fingerprint:
        raise ConfigError(f"{dataset.root}: {stage.name} {shard} was fitted under another split than the splits table "
                          f"({splits.fingerprint[:12]}…) or before it; rerun `{stage.command}`")


def check_trajectory_space(dataset: Dataset, splits: Splits) -> None:
    """The k-means vocabularies and the PCA basis present were fitted under ``splits`` (what the VAE and decoder
    read besides their own logs)."""
    from clear_data.trajectory.tables import PCA, PCA_SHARD, VOCABULARY

    for marker in dataset.markers(VOCABULARY.name):
        check_fitted(dataset, splits, VOCABULARY, marker.shard)
    if dataset.marker(PCA.name, PCA_SHARD) is not None:
        check_fitted(dataset, splits, PCA, PCA_SHARD)


def splits_table(assignment: dict[str, list[tuple[str, str]]], scenes: dict[str, int]) -> pa.Table:
    rows = sorted((log, role, how) for role, entries in assignment.items() for log, how in entries)
    return pa.table({"log_name": pa.array([r[0] for r in rows], pa.string()),
                     "role": pa.array([r[1] for r in rows], pa.string()),
                     "assigned_by": pa.array([r[2] for r in rows], pa.string()),
                     "scenes": pa.array([scenes.get(r[0], 0) for r in rows], pa.int64())})


def read_splits(dataset: Dataset) -> Splits:
    """The dataset's roles; a named error with the command to run when there is no ``splits`` table."""
    if not dataset.has_table(TABLE):
        raise NoDataError(f"{dataset.root}: no splits table (which logs train which network, which are test); run "
                          f"`{SPLIT.command} --dataset {dataset.root}` first")
    table = dataset.read(TABLE, columns=["log_name", "role"])
    roles: dict[str, list[str]] = {r: [] for r in ROLES}
    for log, role in zip(table.column("log_name").to_pylist(), table.column("role").to_pylist()):
        roles[role].append(log)
    return Splits({r: tuple(sorted(v)) for r, v in roles.items()})


def scene_logs(dataset: Dataset, tokens=None) -> dict[str, str]:
    """scene token → its log (every scene, or those of ``tokens``)."""
    import pyarrow.dataset as ds

    table = dataset.read("scenes", columns=["scene_token", "log_name"],
                         filter=None if tokens is None else ds.field("scene_token").isin(list(tokens)))
    return dict(zip(table.column("scene_token").to_pylist(), table.column("log_name").to_pylist()))


def role_tokens(dataset: Dataset, splits: Splits, *roles: str) -> list[str]:
    """Sorted scene tokens of the logs of ``roles``."""
    keep = set(splits.logs(*roles))
    return sorted(t for t, log in scene_logs(dataset).items() if log in keep)
