"""Pool job throughput on a synthetic world: generation + scoring + writing, per scene and per core.

    python -m pipelines.benchmarks.bench_pools [--logs 4] [--frames 40] [--workers 2] [--work DIR] [--scenes 10000]

Builds (or reuses, with ``--work``) a synthetic world with every upstream stage (ingest, metric
cache v1, PCA, a 32-entry vocabulary, positives), then:

1. times the pieces of one scene's pool in this process (one core, BLAS single-threaded):
   reading caches, generation of the 18 schemes, scoring context, scoring 2,016 + 1 trajectories,
   scheme statistics and table building + writing;
2. runs the real job (default grid, ``--workers`` loky processes) from scratch and reports
   scenes/s, scenes/s per core, peak worker RSS and the extrapolated wall time for ``--scenes``.

The machine is shared: the load average is printed beside every figure.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: per-core figures

import numpy as np  # noqa: E402


def _load() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


def prepare(work: Path, logs: int, frames: int, workers: int, metrics: str) -> Path:
    """A dataset with everything the pool job needs; stages are resumable, so a rerun is quick."""
    from pipelines import ingest, metric_cache, pca, positives, synth, vocabulary

    world, root = work / "world", work / "dataset"
    if not (world / "synth_manifest.json").is_file():
        print(synth.run(synth.SynthConfig(out=world, logs=logs, frames=frames, seed=0, images=False)))
    ingest.run(ingest.IngestConfig(world / "navsim_logs", world / "maps", root, workers=workers, progress=False))
    t = time.perf_counter()
    metric_cache.run(metric_cache.MetricCacheConfig(root, workers=workers, progress=False))
    if metrics != "pdms":
        metric_cache.run(metric_cache.MetricCacheConfig(root, "navsim_v2", workers=workers, progress=False))
    print(f"metric cache ready in {time.perf_counter() - t:.1f} s")
    from clear_data.tables import Dataset

    dataset = Dataset(root)
    if not dataset.has_table("pca_basis"):
        pca.run(pca.PcaConfig(root))
    if not dataset.has_table("vocabulary"):
        vocabulary.run(vocabulary.VocabularyConfig(root, size=32))
    positives.run(positives.PositivesConfig(root, workers=workers, progress=False))
    return root


def per_scene(root: Path, scenes: int) -> dict[str, float]:
    """Median CPU seconds per scene of each piece of ``build_pool`` and the writing, in this process."""
    from clear_data.pdm.cache.table import caches_from_table
    from clear_data.pdm.scoring.batch import scoring_context
    from clear_data.pdm.scoring.evaluate import score_candidates
    from clear_data.pdm.versions import PDMS as metric
    from clear_data.pools.generator import GeneratorScene
    from clear_data.pools.labels import k_opt, scheme_geometry, scheme_stats, scheme_values
    from clear_data.pools.pool import build_pool
    from clear_data.pools.tables import candidates_table, labels_table, schemes_table
    from clear_data.tables import Dataset, write_parquet
    from pipelines.pools import PoolsConfig, load_positives, make_plan, select_scenes

    dataset = Dataset(root)
    plan = make_plan(PoolsConfig.from_toml(root), dataset)
    grid = plan.grid
    _, sizes = grid.scheme_arrays()
    index = np.repeat(np.arange(grid.num_schemes), sizes)
    log, (split, tokens) = sorted(select_scenes(dataset, None).items())[0]
    clock = time.process_time
    t = clock()
    caches = {c.scene_token: c for c in caches_from_table(dataset.read_shard(metric.cache_table, log, {"split": split}))}
    read_s = (clock() - t) / len(caches)
    positives = load_positives(dataset, split, log)
    times: dict[str, list[float]] = {k: [] for k in ("generate", "context", "score", "stats", "build_pool", "tables_write")}
    tmp = Path(tempfile.mkdtemp())
    for token in tokens[:scenes]:
        p, cache = positives[token], caches[token]
        scene = GeneratorScene(token, p.expert, p.poses)
        t = clock()
        poses = np.concatenate([plan.generator.generate(scene, s.alpha, s.n, i).poses for i, s in enumerate(grid.schemes)])
        times["generate"].append(clock() - t)
        t = clock()
        context = scoring_context(cache)
        times["context"].append(clock() - t)
        t = clock()
        scores = score_candidates(metric, cache, np.concatenate([poses, p.expert[None]]), context=context)
        times["score"].append(clock() - t)
        t = clock()
        stats = scheme_stats(scores.pdms[:-1], scores.nc[:-1], scores.dac[:-1], index, grid.num_schemes)
        k_opt(scheme_values(stats, sizes, plan.rule), sizes)
        scheme_geometry(poses, p.expert, index, sizes)
        times["stats"].append(clock() - t)
        t = clock()
        pool = build_pool(scene, plan.generator, grid, plan.seed, (metric,), {"pdms": cache}, plan.rule)
        times["build_pool"].append(clock() - t)
        t = clock()
        write_parquet(candidates_table([pool], log, grid, "bench", plan.computed), tmp / "c.parquet")
        write_parquet(schemes_table([pool], log, grid, plan.computed), tmp / "s.parquet")
        write_parquet(labels_table([pool], log, grid, plan.computed, "pdms", plan.rule), tmp / "l.parquet")
        times["tables_write"].append(clock() - t)
    shutil.rmtree(tmp)
    out = {k: float(np.median(v)) for k, v in times.items()}
    out["read_caches"] = read_s
    return out


def job(root: Path, workers: int, metrics: str) -> tuple[float, int, float, float]:
    """Wall seconds, scenes, worker CPU seconds and peak worker RSS of a from-scratch pool job."""
    from clear_data.tables import Dataset
    from pipelines.pools import STAGE, TABLES, PoolsConfig, run

    dataset = Dataset(root)
    for table in TABLES:
        shutil.rmtree(dataset.root / table, ignore_errors=True)
    shutil.rmtree(dataset.root / "_done" / STAGE, ignore_errors=True)
    t = time.perf_counter()
    summary = run(PoolsConfig.from_toml(root, workers=workers, metrics=metrics, progress=True))
    wall = time.perf_counter() - t
    print(summary.render())
    cpu = sum(r.extra.get("cpu_s", 0.0) for r in summary.jobs.results)
    return wall, summary.scenes, cpu, summary.max_rss_mb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--work", type=Path, default=None, help="keep the world and upstream stages here between runs")
    parser.add_argument("--sample", type=int, default=8, help="scenes timed piece by piece")
    parser.add_argument("--scenes", type=int, default=10_000, help="extrapolate the wall time to this many scenes")
    parser.add_argument("--metrics", choices=("pdms", "epdms", "both"), default="pdms", help="what the job labels with")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_pools_"))
    root = prepare(work, args.logs, args.frames, args.workers, args.metrics)
    pieces = per_scene(root, args.sample)
    print(f"\nper scene, one core, median of {args.sample} ({_load()}):")
    for name in ("read_caches", "generate", "context", "score", "stats", "build_pool", "tables_write"):
        print(f"  {name:15s} {1e3 * pieces[name]:8.1f} ms" + ("   (= generate + context + score + stats)" if name == "build_pool" else ""))
    one = pieces["build_pool"] + pieces["tables_write"] + pieces["read_caches"]
    print(f"  → {one:.3f} CPU s per scene = {1 / one:.2f} scenes/s per core; "
          f"{args.scenes} scenes on {args.workers} idle cores ≈ {args.scenes * one / args.workers / 3600:.2f} h")
    wall, scenes, cpu, rss = job(root, args.workers, args.metrics)
    rate = scenes / wall
    print(f"\njob (--metrics {args.metrics}): {scenes} scenes in {wall:.1f} s wall with {args.workers} workers = {rate:.2f} scenes/s "
          f"({rate / args.workers:.2f} scenes/s per core); worker CPU {cpu / scenes:.3f} s per scene; "
          f"peak worker RSS {rss:.0f} MB ({_load()})")
    print(f"  {args.scenes} scenes ({args.scenes * 2016 / 1e6:.1f} M labelled candidates) on {args.workers} cores: "
          f"{args.scenes / rate / 3600:.2f} h at this wall rate, {args.scenes * cpu / scenes / args.workers / 3600:.2f} h "
          f"from worker CPU time (an idle machine)")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
