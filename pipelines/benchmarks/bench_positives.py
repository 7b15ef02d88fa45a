"""Time the positives stage per scene and report positives per scene, on an ingested dataset.

    python -m pipelines.benchmarks.bench_positives --dataset DATASET --size 4096 [--workers 1] [--json]

Runs the v1 metric cache where it is missing (timed apart), and when the dataset has no vocabulary
of size K writes one k-means'd from kinematic rollouts (8 K of them): a small world has fewer than
K distinct expert futures, so the vocabulary stage itself cannot build K = 4096 there. Then it
times the phases of one scene (cache decode, scoring context, the batched K + 1 scoring call, gates
+ FPS) on the first few scenes, and the whole stage from scratch (done markers of the stage are
retracted first, with what was built from them; the stage is deterministic, so its tables come back
with the same bytes). The load
average is printed beside the figures: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from clear_data.navsim.stage import log_shards
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.scoring.batch import scoring_context
from clear_data.pdm.versions import PDMS
from clear_data.positives.config import SelectionConfig
from clear_data.positives.select import select_positives
from clear_data.positives.table import STAGE
from clear_data.tables import Dataset
from clear_data.trajectory.experts import read_log_experts
from clear_data.trajectory.tables import VOCABULARY, read_vocabulary, vocabulary_shard, vocabulary_sizes
from pipelines import metric_cache, positives


def ensure_vocabulary(dataset: Dataset, size: int, seed: int) -> float:
    """Seconds spent writing a kinematic vocabulary of ``size`` (0 when one exists)."""
    if size in vocabulary_sizes(dataset):
        return 0.0
    from clear_data.trajectory.kinematic import sample_trajectories
    from clear_data.trajectory.maneuvers import ManeuverConfig
    from clear_data.trajectory.tables import vocabulary_table
    from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary

    start = time.perf_counter()
    sample = sample_trajectories(8 * size, seed=seed)
    vocab = build_vocabulary(sample.poses, KMeansConfig(size=size, seed=seed, max_iter=10))
    writer = dataset.begin(VOCABULARY.name, vocabulary_shard(size))
    writer.write("vocabulary", vocabulary_table(vocab, sample.speed0, ManeuverConfig())[0], {"size": str(size)},
                 name="vocabulary")
    writer.commit({"benchmark": "kinematic", "seed": seed}, {"size": size, "source": "kinematic", "source_hz": 2})
    return time.perf_counter() - start


def phase_times(dataset: Dataset, size: int, scenes: int, selection: SelectionConfig) -> dict[str, float]:
    """Median seconds per scene of each phase, over the first ``scenes`` scenes of the first log."""
    vocabulary = read_vocabulary(dataset, size)
    logs = log_shards(dataset)
    log = sorted(logs)[0]
    split = logs[log][0]
    start = time.perf_counter()
    caches = caches_from_table(dataset.read_shard(PDMS.cache_table, log, {"split": split}))
    decode = (time.perf_counter() - start) / max(len(caches), 1)
    experts = read_log_experts(dataset, split, log)
    rows = {"context": [], "score_gates_fps": []}
    for cache in caches[:scenes]:
        t0 = time.perf_counter()
        context = scoring_context(cache)
        t1 = time.perf_counter()
        poses, maneuver = experts[cache.scene_token]
        select_positives(cache, vocabulary, poses, maneuver, selection, PDMS, context)  # K + 1 scored in one call
        rows["context"].append(t1 - t0)
        rows["score_gates_fps"].append(time.perf_counter() - t1)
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
    for marker in dataset.markers(STAGE.name):  # redo the stage from scratch (and retract what was built on it)
        dataset.retract(STAGE.name, marker.shard)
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
              f"score K+1={args.size + 1} + gates + FPS {p['score_gates_fps_s']} s")
        print(f"stage {row['stage_s']} s wall for {summary.scenes_computed} scenes = {row['s_per_scene_wall']} s/scene "
              f"with {args.workers} worker(s) ({row['s_per_scene']} s/scene of task time); "
              f"load average {row['load_avg'][0]} → {row['load_avg'][1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
