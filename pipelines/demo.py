"""The demo: synthesize a small NAVSIM-format world and run the whole pipeline on it, data and models.

synth (with camera images) → ingest → split (a role per log) → metric caches → vocabulary →
positives → PCA → features (bev) → train vae → train decoder (generative logs) → pools
(clear-decoder, on the contrastive, validation and test logs) → qa → train llm (cognitive logs) →
llm-features → train scheduler → train scorer (LLM, and visual for ablation row a; contrastive logs)
→ plan → evaluate → report (test logs). Every stage is the real job with small settings
(``DemoConfig``); the world has many short logs so that every role gets logs of its own. The
printout ends with where the report, the figures and the tables are.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from clear_data.pdm.versions import metric_version
from clear_data.pools.schemes import SchemeGrid
from clear_data.tables import Dataset

EXAMPLE_SQL = """
SELECT maneuver, count(*) AS scenes, round(avg(list_extract(ego_velocity, 1)), 2) AS mean_speed_mps
FROM scenes GROUP BY maneuver ORDER BY scenes DESC
"""


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("demo_out")
    logs: int = 20  # the split's roles get 8 / 4 / 4 / 2 / 2 logs (pipelines/configs/splits.toml)
    frames: int = 24  # per log: 11 scenes each (NAVSIM windows of 14 frames, stride 1)
    seed: int = 0
    workers: int = 2
    vocabulary_size: int = 32  # the demo world has ~100 distinct expert futures
    max_positives: int = 8
    pca_variance: float = 0.999  # finer than the stage's 99.5% default: α = 1 candidates land within ~0.1 m of the expert
    image_size: tuple[int, int] = (640, 360)  # the renderer's cost is per pixel; NAVSIM's 1920×1080 is a flag away
    quick: bool = False  # one epoch per network, no images, N = 16 pools, 8 LLM training scenes: every stage runs,
    # nothing is learned (the test)
    progress: bool = True


DEMO_EPOCHS = {"vae": 30, "decoder": 40, "llm": 1, "scheduler": 30, "scorer": 8}
DEMO_PRESETS = {"vae": "small", "decoder": "small", "llm": "tiny", "scheduler": "tiny", "scorer": "tiny"}
DEMO_BATCH = {"vae": 128, "decoder": 16, "llm": 2, "scheduler": 16, "scorer": 8}  # llm: scenes (share_prompt)


def _train(dataset: Path, model: str, config: DemoConfig, name: str = "default", **sections) -> None:
    from pipelines.train import TrainJob, load_settings, run

    epochs = 1 if config.quick else DEMO_EPOCHS[model]
    overrides = {"model": {"preset": DEMO_PRESETS[model]},
                 "train": {"epochs": epochs, "batch_size": DEMO_BATCH[model], "eval_every_epochs": max(epochs // 5, 1)},
                 **sections}
    summary = run(TrainJob(dataset, model, name, load_settings(model, None, overrides), progress=config.progress))
    print(summary.render())


def run(config: DemoConfig) -> int:
    import polars as pl

    from clear_data.tables.sql import query
    from pipelines import (
        evaluate,
        features,
        ingest,
        llm_features,
        metric_cache,
        pca,
        plan,
        pools,
        positives,
        qa,
        report,
        split,
        synth,
        vocabulary,
    )

    start = time.perf_counter()
    out = Path(config.out)
    world, root = out / "world", out / "dataset"
    print(synth.run(synth.SynthConfig(out=world, logs=config.logs, seed=config.seed, frames=config.frames,
                                      images=not config.quick, image_size=config.image_size, workers=config.workers)))
    summary = ingest.run(ingest.IngestConfig(world / "navsim_logs", world / "maps", root, workers=config.workers))
    print(summary.render())
    if summary.exit_code:
        return summary.exit_code
    dataset = Dataset(root)
    print(split.run(split.SplitConfig(root)).render())
    for version in ("pdms", "epdms"):
        cache = metric_cache.run(metric_cache.MetricCacheConfig(root, version, workers=config.workers))
        print(cache.render([metric_version(version).cache_table, "failures"]))
    print(vocabulary.run(vocabulary.VocabularyConfig(root, size=config.vocabulary_size)).render())
    print(positives.run(positives.PositivesConfig(root, max_positives=config.max_positives, workers=config.workers)).render())
    print(pca.run(pca.PcaConfig(root, variance_target=config.pca_variance)).render())
    print(features.run(features.FeaturesConfig(root, workers=config.workers)).render())

    _train(root, "vae", config)
    _train(root, "decoder", config)
    grid = {"grid": SchemeGrid(sizes=(16,))} if config.quick else {}
    summary = pools.run(pools.PoolsConfig.from_toml(root, generator="clear-decoder", workers=config.workers,
                                                    roles=("contrastive", "validation", "test"),
                                                    figures_dir=out / "figures", **grid))
    print(summary.render())
    if summary.exit_code:
        return summary.exit_code

    print(qa.run(qa.QaJobConfig(root, workers=config.workers)).render())
    _train(root, "llm", config, **({"data": {"max_train_scenes": 8}, "eval": {"per_type": 1}} if config.quick else {}))
    print(llm_features.run(llm_features.LlmFeaturesConfig(root, root / "models" / "llm" / "default")).render())
    _train(root, "scheduler", config)
    n = {"n": 16} if config.quick else {}  # the scorer's examples: pools of this N
    _train(root, "scorer", config, data=n)
    _train(root, "scorer", config, name="visual", data={"memory": "visual", **n})

    submission = out / "submission.parquet"
    print(plan.run(plan.PlanConfig(root, submission)).render())
    print(evaluate.run(evaluate.EvaluateConfig(root, submission, "pdms", out / "evaluation")).render())
    path = report.run(report.ReportConfig(root, workers=config.workers, progress=config.progress))

    for name, sql in {"scenes by maneuver": EXAMPLE_SQL, **pools.EXAMPLE_SQL}.items():
        print(f"\n{name}:{sql}")
        print(pl.from_arrow(query(dataset, sql)))
    print("\n" + "\n".join(path.read_text().splitlines()[:20]))
    print(f"\ndemo finished in {time.perf_counter() - start:.1f} s")
    print(f"  report (Markdown + PNG):           {path}  ({path.parent / 'ablation.png'})")
    print(f"  world (NAVSIM logs, nuPlan maps):  {world}")
    print(f"  dataset (parquet tables):          {root}   → clear-data info --dataset {root}")
    print(f"  trained networks (+ curves, figures): {root / 'models'}  (decoder: figure2.png)")
    print(f"  pool figures (pools_*.png, bev_*.png): {out / 'figures'}")
    print(f"  submission + per-token scores:     {submission}, {out / 'evaluation'}")
    return 0
