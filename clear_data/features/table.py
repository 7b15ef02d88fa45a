"""The ``features`` table: per scene and encoder, a token grid (T, D) in float16.

Both encoders write the same layout, partitioned by ``encoder`` (bev | vjepa2) and ``split``, one
shard per log, so the two can coexist and every model reads features one way. The stage of an
encoder is ``features_<encoder>``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from clear_data.errors import ConfigError, SchemaError
from clear_data.jobs.stage import Stage
from clear_data.tables import Dataset
from clear_data.tables.codecs import nested

TABLE = "features"
ENCODERS = ("bev", "vjepa2")


def features_stage(encoder: str) -> Stage:
    if encoder not in ENCODERS:
        raise ConfigError(f"--encoder must be one of {', '.join(ENCODERS)}, got {encoder!r}")
    return Stage(f"features_{encoder}", (TABLE, "failures"), f"clear-data features --encoder {encoder}")


@dataclass(frozen=True)
class SceneFeatures:
    """The token grid of one scene."""

    scene_token: str
    input_frames: list[str]  # frame tokens the encoder read, oldest first
    tokens: np.ndarray  # (T, D) float16


def features_table(rows: list[SceneFeatures], log_name: str, encoder: str, checkpoint: str) -> pa.Table:
    """One shard's rows (without the partition columns)."""
    shapes = {r.tokens.shape for r in rows}
    if len(shapes) > 1:
        raise SchemaError(f"features of log {log_name}: token grids of different shapes {sorted(shapes)}")
    t, d = shapes.pop() if shapes else (0, 0)
    grid = np.stack([r.tokens for r in rows]).astype(np.float16) if rows else np.zeros((0, t, d), np.float16)
    n = len(rows)
    return pa.table({
        "scene_token": pa.array([r.scene_token for r in rows], pa.string()),
        "log_name": pa.array([log_name] * n, pa.string()),
        "checkpoint": pa.array([checkpoint] * n, pa.string()),
        "input_frames": pa.array([r.input_frames for r in rows], pa.list_(pa.string())),
        "num_tokens": pa.array(np.full(n, t, np.int64), pa.int64()),
        "token_dim": pa.array(np.full(n, d, np.int64), pa.int64()),
        "tokens": nested(grid, pa.float16()),
    })


GRID_COLUMNS = ["scene_token", "num_tokens", "token_dim", "tokens"]  # what feature_grids reads


def feature_grids(table: pa.Table) -> dict[str, np.ndarray]:
    """Rows of the table (at least GRID_COLUMNS) → scene_token → (T, D) float16."""
    if not table.num_rows:
        return {}
    t, d = table["num_tokens"][0].as_py(), table["token_dim"][0].as_py()
    flat = table.column("tokens").combine_chunks().flatten().flatten().to_numpy(zero_copy_only=False)
    return dict(zip(table.column("scene_token").to_pylist(), flat.reshape(table.num_rows, t, d)))


def read_features(dataset: Dataset, encoder: str, split: str, log: str) -> dict[str, np.ndarray]:
    """scene_token → (T, D) float16 of one log shard."""
    return feature_grids(dataset.read_shard(TABLE, log, {"encoder": encoder, "split": split}, columns=GRID_COLUMNS))
