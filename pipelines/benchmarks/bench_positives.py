"""Time the positives stage per scene and report positives per scene, on an ingested dataset.

    python -m pipelines.benchmarks.bench_positives --dataset DATASET --size 4096 [--workers 1] [--json]

Runs the v1 metric cache where it is missing (timed apart), and when the dataset has no vocabulary
of size K writes one k-means'd from kinematic rollouts (8 K of them): a small world has fewer than
K distinct expert futures, so the vocabulary stage itself cannot build K = 4096 there. Then it
times the phases of one scene (cache decode, scoring context, the batched K + 1 scoring call, gates
+ FPS) on the first few scenes, and the whole stage from scratch (done markers of the stage are
removed first; the stage is deterministic, so the tables come back with the same bytes). The load
average is printed beside the figures: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
from clear_data.positives.inputs import read_log_experts, read_vocabulary, vocabulary_sizes

from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.batch import scoring_context
from clear_data.pdm.scoring.evaluate import score_candidates
from clear_data.pdm.versions import PDMS
from clear_data.positives import AdmissionScores, SelectionConfig, admission_gates, farthest_point_sampling
from clear_data.positives.sampling import scene_rng
from clear_data.tables import Dataset
from pipelines import metric_cache, positives


def ensure_vocabulary(dataset: Dataset, size: int, seed: int) -> float:
    """Seconds spent writing a kinematic vocabulary of ``size`` (0 when one exists)."""
    if size in vocabulary_sizes(dataset):
        return 0.0
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary
    from pipelines.vocabulary import vocabulary_table

    start = time.perf_counter()
    sample = sample_trajectories(8 * size, seed=seed)
    vocab = build_vocabulary(sample.poses, KMeansConfig(size=size, seed=seed, max_iter=10))
    dataset.write_shard("vocabulary", vocabulary_table(vocab, sample.speed0, ManeuverConfig())[0], "vocabulary",
                        {"size": str(size)})
    return time.perf_counter() - start


def phase_times(dataset: Dataset, size: int, scenes: int, selection: SelectionConfig) -> dict[str, float]:
    """Median seconds per scene of each phase, over the first ``scenes`` scenes of the first log."""
    vocabulary = read_vocabulary(dataset, size)
    splits = metric_cache.log_shards(dataset)
    log = sorted(splits)[0]
    start = time.perf_counter()
    caches = caches_from_table(dataset.read_shard("metric_cache_v1", log, {"split": splits[log]}))
    decode = (time.perf_counter() - start) / max(len(caches), 1)
    experts = read_log_experts(dataset, splits[log], log)
    rows = {"context": [], "score": [], "gates_fps": []}
    for cache in caches[:scenes]:
        t0 = time.perf_counter()
        context = scoring_context(cache)
        t1 = time.perf_counter()
        batch = np.concatenate([vocabulary.poses, experts[cache.scene_token][0][None]])  # (K + 1, 8, 3)
        scores = AdmissionScores.of(score_candidates(PDMS, cache, batch, context=context))
        t2 = time.perf_counter()
        feasible = np.flatnonzero(admission_gates(scores, selection.thresholds).all(axis=0)[:size])
        if len(feasible):
            start_row = int(scene_rng(selection.seed, cache.scene_token).integers(len(feasible)))
            farthest_point_sampling(vocabulary.poses[feasible], selection.max_positives, start_row)
        rows["context"].append(t1 - t0)
        rows["score"].append(t2 - t1)
        rows["gates_fps"].append(time.perf_counter() - t2)
    return {"decode_s": decode, **{f"{k}_s": float(np.median(v)) for k, v in rows.items()}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--size", type=int, default=4096, help="vocabulary size K")
    parser.add_argument("--max-positives", type=int, default=32)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--phase-scenes", type=int, default=5, help="scenes timed phase by phase")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    dataset = Dataset(args.dataset)
    load0 = os.getloadavg()[0]
    start = time.perf_counter()
    cache = metric_cache.run(metric_cache.MetricCacheConfig(dataset.root, workers=args.workers, progress=False))
    cache_s = time.perf_counter() - start
    vocab_s = ensure_vocabulary(dataset, args.size, args.seed)
    config = positives.PositivesConfig(dataset.root, args.size, args.max_positives, args.workers, args.seed, progress=False)
    phases = phase_times(dataset, args.size, args.phase_scenes, config.selection())
    shutil.rmtree(dataset.root / "_done" / positives.STAGE, ignore_errors=True)
    summary = positives.run(config)
    row = {
        "dataset": str(dataset.root), "size": args.size, "max_positives": args.max_positives, "workers": args.workers,
        "scenes": summary.scenes, "mean_positives": round(summary.mean_kept, 2), "min_positives": summary.min_kept,
        "share_fewer_than_max": round(summary.share_fewer_than_max, 4), "flagged": summary.flagged,
        "failed_scenes": summary.failed_scenes, "stage_s": round(summary.jobs.seconds, 1),
        "s_per_scene": round(summary.seconds_per_scene, 3),
        "s_per_scene_wall": round(summary.jobs.seconds / max(summary.scenes_computed, 1), 3),
        "phases_s": {k: round(v, 3) for k, v in phases.items()},
        "metric_cache_s": round(cache_s, 1), "metric_cache_written": cache.count("done"),
        "vocabulary_build_s": round(vocab_s, 1), "load_avg": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }
    if args.json:
        print(json.dumps(row))
    else:
        print(summary.render())
        p = row["phases_s"]
        print(f"per scene (median of {args.phase_scenes}): decode {p['decode_s']} s, scoring context {p['context_s']} s, "
              f"score K+1={args.size + 1} {p['score_s']} s, gates+FPS {p['gates_fps_s']} s")
        print(f"stage {row['stage_s']} s wall for {summary.scenes_computed} scenes = {row['s_per_scene_wall']} s/scene "
              f"with {args.workers} worker(s) ({row['s_per_scene']} s/scene of task time); "
              f"load average {row['load_avg'][0]} → {row['load_avg'][1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
