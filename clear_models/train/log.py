"""The training log of a run: ``train_log.parquet`` (schemas/train_log.toml) and its curves PNG.

Long format — one row per (step, phase, quantity) — so any model's curves are one SQL query:
``clear-data sql --dataset D "SELECT step, value FROM train_log WHERE model = 'vae' AND name = 'loss'"``.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from clear_data.tables import load_schema, write_parquet

TRAIN_LOG = "train_log"
LOG_FILE = "train_log.parquet"
CURVES_FILE = "curves.png"
_COLUMNS = ("model", "run", "step", "epoch", "phase", "name", "value", "seconds")


def write_log(run_dir: Path, rows: list[dict]) -> Path:
    schema = load_schema(TRAIN_LOG)
    path = Path(run_dir) / LOG_FILE
    table = pa.table({c: [r[c] for r in rows] for c in _COLUMNS}, schema=pa.schema([schema.arrow.field(c) for c in _COLUMNS]))
    write_parquet(schema.conform(table, str(path)), path)
    return path


def read_log(path: Path) -> pa.Table:
    schema = load_schema(TRAIN_LOG)
    schema.check_read(pq.read_schema(path), str(path), partitioned=False)
    return pq.read_table(path)


def plot_curves(run_dir: Path, rows: list[dict], title: str) -> Path:
    """One panel per logged quantity (train and held-out on the same axes), step on x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["name"] for r in rows if r["name"] not in ("samples_per_s",)})
    cols = min(3, max(len(names), 1))
    rows_n = (len(names) + cols - 1) // cols or 1
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 2.8 * rows_n), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        for phase, style in (("train", "-"), ("eval", "o-")):
            points = sorted((r["step"], r["value"]) for r in rows if r["name"] == name and r["phase"] == phase)
            if points:
                ax.plot(*zip(*points), style, label=phase, markersize=3)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(run_dir) / CURVES_FILE
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
