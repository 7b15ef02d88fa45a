"""Rows of the ``failures`` table: what a stage could not process, with the named error, so the rest lands."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from clear_data.errors import ClearDataError


@dataclass(frozen=True)
class SceneFailure:
    scene_token: str | None  # None: the whole shard (e.g. an unreadable log)
    error: ClearDataError


def failures_table(shard: str, failures: list[SceneFailure]) -> pa.Table:
    """Rows of the ``failures`` table (without its ``stage`` partition column)."""
    return pa.table(
        {
            "shard": pa.array([shard] * len(failures), pa.string()),
            "scene_token": pa.array([f.scene_token for f in failures], pa.string()),
            "error_type": pa.array([type(f.error).__name__ for f in failures], pa.string()),
            "error": pa.array([str(f.error) for f in failures], pa.string()),
        }
    )
