"""The ingest stage's facts: one shard per log pickle, named after the log file."""

from __future__ import annotations

from pathlib import Path

from clear_data.jobs.stage import Stage
from clear_data.tables import Dataset

LOG_TABLES = ("frames", "agents", "traffic_lights", "scenes", "cameras")
INGEST = Stage("ingest", LOG_TABLES + ("failures",), "clear-data ingest")


def log_shard_name(path: Path) -> str:
    """Shard of a log pickle: its file name without ``.pkl`` (NAVSIM names logs uniquely)."""
    return Path(path).name.removesuffix(".pkl")


def log_shards(dataset: Dataset) -> dict[str, tuple[str, str]]:
    """log → (split, map location) of every ingested log that holds scenes."""
    return {m.shard: (m.extra["split"], m.extra["map_location"]) for m in dataset.markers(INGEST.name)
            if "map_location" in m.extra and dataset.marker(INGEST.name, m.shard) is not None}
