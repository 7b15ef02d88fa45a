"""The demo: synthesize a small NAVSIM-format world and run every stage on it, then summarise."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.pdm.versions import PDMS
from clear_data.tables import Dataset, write_parquet
from clear_data.tables.codecs import nested
from clear_data.tables.sql import query

EXAMPLE_SQL = """
SELECT maneuver, count(*) AS scenes, round(avg(list_extract(ego_velocity, 1)), 2) AS mean_speed_mps
FROM scenes GROUP BY maneuver ORDER BY scenes DESC
"""


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("demo_out")
    logs: int = 4
    seed: int = 0
    workers: int = 2
    vocabulary_size: int = 32  # the demo world has ~100 distinct expert futures
    max_positives: int = 8
    pca_variance: float = 0.999  # finer than the stage's 99.5% default: α = 1 candidates land within ~0.1 m of the expert


def constant_velocity(speed: np.ndarray) -> np.ndarray:
    """NAVSIM's ConstantVelocityAgent: straight ahead at the current speed.  (S,) → (S, 8, 3)"""
    t = 0.5 * np.arange(1, 9)
    poses = np.zeros((len(speed), 8, 3))
    poses[:, :, 0] = speed[:, None] * t
    return poses


def baseline_candidates(dataset: Dataset, path: Path) -> pa.Table:
    """Expert (id 0) and constant-velocity (id 1) trajectory of every scene, in the `score` input format."""
    scenes = dataset.read("scenes", columns=["scene_token", "future_poses", "ego_velocity"]).to_pylist()
    tokens = [s["scene_token"] for s in scenes]
    expert = np.array([s["future_poses"] for s in scenes], dtype=np.float64)
    speed = np.array([np.hypot(*s["ego_velocity"]) for s in scenes], dtype=np.float64)
    poses = np.concatenate([expert, constant_velocity(speed)])
    table = pa.table({"scene_token": pa.array(tokens * 2, pa.string()),
                      "candidate_id": pa.array([0] * len(tokens) + [1] * len(tokens), pa.int64()),
                      "poses": nested(poses, pa.float64())})
    write_parquet(table, path)
    return table


def run(config: DemoConfig) -> int:
    import polars as pl

    from pipelines import ingest, metric_cache, pca, pools, positives, score, synth, vocabulary

    start = time.perf_counter()
    out = Path(config.out)
    world, dataset_dir = out / "world", out / "dataset"
    print(synth.run(synth.SynthConfig(out=world, logs=config.logs, seed=config.seed)))
    summary = ingest.run(ingest.IngestConfig(world / "navsim_logs", world / "maps", dataset_dir, workers=config.workers))
    print(summary.render())
    if summary.exit_code:
        return summary.exit_code
    dataset = Dataset(dataset_dir)
    cache = metric_cache.run(metric_cache.MetricCacheConfig(dataset_dir, workers=config.workers))
    print(cache.render(["metric_cache_v1", "failures"]))

    candidates = out / "baselines.parquet"
    baseline_candidates(dataset, candidates)
    scores = score.run(score.ScoreConfig(candidates, out / "baseline_scores.parquet", dataset=dataset_dir, workers=config.workers))
    frame = pl.from_arrow(scores.table).with_columns(
        pl.when(pl.col("candidate_id") == 0).then(pl.lit("expert")).otherwise(pl.lit("constant_velocity")).alias("agent"))
    print("\nPDMS (NAVSIM v1.1) of the expert and a constant-velocity agent, mean over scenes:")
    print(frame.group_by("agent").agg(pl.len().alias("scenes"), *[pl.col(c).mean().round(3) for c in PDMS.columns])
          .sort("agent", descending=True))

    print(vocabulary.run(vocabulary.VocabularyConfig(dataset_dir, size=config.vocabulary_size)).render())
    print(positives.run(positives.PositivesConfig(dataset_dir, max_positives=config.max_positives, workers=config.workers)).render())
    print(pca.run(pca.PcaConfig(dataset_dir, variance_target=config.pca_variance)).render())
    summary = pools.run(pools.PoolsConfig.from_toml(dataset_dir, workers=config.workers, figures_dir=out / "figures"))
    print(summary.render())
    for name, sql in {"scenes by maneuver": EXAMPLE_SQL, **pools.EXAMPLE_SQL}.items():
        print(f"\n{name}:{sql}")
        print(pl.from_arrow(query(dataset, sql)))
    if summary.exit_code:
        return summary.exit_code
    print(f"\ndemo finished in {time.perf_counter() - start:.1f} s")
    print(f"  world (NAVSIM logs, nuPlan maps):  {world}")
    print(f"  dataset (parquet tables):          {dataset_dir}   → clear-data info --dataset {dataset_dir}")
    print(f"  figures (pools_*.png, bev_*.png):  {out / 'figures'}")
    print(f"  baseline scores:                   {out / 'baseline_scores.parquet'}")
    return 0
