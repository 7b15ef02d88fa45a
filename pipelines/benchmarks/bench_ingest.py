"""Ingest throughput on a synthetic world of ≥ 1,000 scenes (a benchmark script, not a test).

    python -m pipelines.benchmarks.bench_ingest [--logs 40] [--frames 40] [--workers 1]

Prints scenes/s for the whole stage (logs + maps, one process per worker) and for the per-log
work alone (read pickle → validate → 4 tables → atomic parquet writes), per core.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from clear_data.navsim import records
from clear_data.navsim.log import read_log
from clear_data.navsim.scenes import SceneFilter, cut_scenes
from clear_data.tables import Dataset
from pipelines.ingest import IngestConfig, find_logs, run
from pipelines.synth import SynthConfig
from pipelines.synth import run as synth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--logs", type=int, default=40)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    try:
        world = synth(SynthConfig(out=root / "world", logs=args.logs, frames=args.frames, seed=1, images=False))
        print(world)
        start = time.perf_counter()
        summary = run(IngestConfig(root / "world" / "navsim_logs", root / "world" / "maps", root / "ds",
                                   workers=args.workers, progress=False))
        stage = time.perf_counter() - start
        scenes = summary.rows("scenes")
        print(f"whole stage (workers={args.workers}): {scenes} scenes in {stage:.2f} s = {scenes / stage:.0f} scenes/s")

        dataset = Dataset(root / "per_log")
        start = time.perf_counter()
        n = 0
        for path in find_logs(root / "world" / "navsim_logs"):
            log = read_log(path)
            windows = cut_scenes(log, SceneFilter())
            tables = {"frames": records.frames_table(log), "agents": records.agents_table(log),
                      "traffic_lights": records.traffic_lights_table(log),
                      "scenes": records.scenes_table(log, windows, SceneFilter())}
            for name, table in tables.items():
                dataset.write_shard(name, table, path.stem, {"split": "bench"})
            n += len(windows)
        per_log = time.perf_counter() - start
        print(f"per-log work, one core: {n} scenes in {per_log:.2f} s = {n / per_log:.0f} scenes/s per core")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
