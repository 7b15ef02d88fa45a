"""The demo: synthesize a small NAVSIM-format world and run every stage on it, then summarise."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from clear_data.tables import Dataset
from clear_data.tables.sql import query

EXAMPLE_SQL = """
SELECT log_name, count(*) AS scenes, round(avg(list_extract(ego_velocity, 1)), 2) AS mean_speed_mps
FROM scenes GROUP BY log_name ORDER BY log_name
"""


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("demo_out")
    logs: int = 4
    seed: int = 0
    workers: int = 2


def run(config: DemoConfig) -> int:
    import polars as pl

    from pipelines import ingest, synth

    start = time.perf_counter()
    world = Path(config.out) / "world"
    dataset_dir = Path(config.out) / "dataset"
    print(synth.run(synth.SynthConfig(out=world, logs=config.logs, seed=config.seed)))
    summary = ingest.run(ingest.IngestConfig(world / "navsim_logs", world / "maps", dataset_dir, workers=config.workers))
    print(summary.render(ingest.LOG_TABLES))
    if summary.failed:
        return 1
    dataset = Dataset(dataset_dir)
    print(f"\nExample query:{EXAMPLE_SQL}")
    print(pl.from_arrow(query(dataset, EXAMPLE_SQL)))
    print(f"\ndemo finished in {time.perf_counter() - start:.1f} s; dataset at {dataset_dir}")
    print(f"try: clear-data info --dataset {dataset_dir}")
    return 0
