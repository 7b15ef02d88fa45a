"""The ingest stage's facts: one shard per log pickle, named after the log file."""

from __future__ import annotations

from pathlib import Path

from clear_data.jobs.stage import Stage

LOG_TABLES = ("frames", "agents", "traffic_lights", "scenes", "cameras")
INGEST = Stage("ingest", LOG_TABLES + ("failures",), "clear-data ingest")


def log_shard_name(path: Path) -> str:
    """Shard of a log pickle: its file name without ``.pkl`` (NAVSIM names logs uniquely)."""
    return Path(path).name.removesuffix(".pkl")
