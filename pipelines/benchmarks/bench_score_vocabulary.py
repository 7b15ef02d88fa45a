"""Time score-vocabulary with an 8,192-entry vocabulary over the demo world; project to navtrain.

    python -m pipelines.benchmarks.bench_score_vocabulary [--work DIR] [--logs 4] [--size 8192]
        [--metric epdms] [--progress-mode gen_gt] [--rule ztrs] [--hz 10] [--workers 1] [--export gtrs] [--json]

Builds (once, under ``--work``) the demo world (``synth --logs 4 --no-images``), ingests it and
caches the metric (timed apart), writes a GTRS-style ``traj_final/{K}.npy`` of K kinematic
rollouts at 10 Hz and imports it (``--hz 2``: its rows 4, 9, …, 39 as an 8-pose file, so the two
rates can be timed side by side; the demo world has ~100 distinct expert futures, too few for a
K-means vocabulary of 8,192), then scores every scene × entry from scratch (the setting's markers
are removed first; the job is deterministic) and exports the labels. Reports scenes/s, CPU s per
scene (one BLAS thread, so per core), the workers' peak RSS, bytes per scene, and the projection
for navtrain (103,288 tokens) on this machine's cores and on 112, beside Hydra-MDP's ~3 days on
112 cores for 4,096 entries (Hydra-MDP issue #11). The load average is printed: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

from pipelines.benchmarks._common import np  # _common pins BLAS to one thread before it loads numpy

NAVTRAIN_TOKENS = 103_288
HYDRA = {"entries": 4096, "cores": 112, "days": 3.0}  # Hydra-MDP #11: 4,096 entries × navtrain, ~3 days on 112 cores


def prepare(work: Path, logs: int, metric: str) -> tuple[Path, dict]:
    """The demo world's dataset with its metric cache (built once), and the seconds each step took."""
    from pipelines import ingest, metric_cache, synth

    world, root, took = work / "world", work / "dataset", {}
    if not (world / "navsim_logs").is_dir():
        start = time.perf_counter()
        synth.run(synth.SynthConfig(out=world, logs=logs, seed=0, images=False))
        took["synth_s"] = time.perf_counter() - start
    start = time.perf_counter()
    ingest.run(ingest.IngestConfig(world / "navsim_logs", world / "maps", root, progress=False))
    metric_cache.run(metric_cache.MetricCacheConfig(root, metric, progress=False))
    took["ingest_and_cache_s"] = time.perf_counter() - start
    return root, took


def import_vocabulary(work: Path, root: Path, size: int, hz: int = 10) -> float:
    """Seconds to import a GTRS-style (K, 40, 3) float32 10 Hz file of K kinematic rollouts (hz 2: its 2 Hz rows)."""
    from clear_data.trajectory.kinematic import sample_trajectories
    from pipelines.vocabulary import VocabularyConfig, run

    path = work / f"{size}_{hz}hz.npy"
    if not path.is_file():
        poses = sample_trajectories(size, seed=0, num_poses=40, dt_s=0.1).poses.astype(np.float32)
        np.save(path, poses if hz == 10 else poses[:, 4::5])
    start = time.perf_counter()
    run(VocabularyConfig(root, None, import_file=path))
    return time.perf_counter() - start


def projection(cpu_s_per_scene: float, size: int, cores: int) -> dict:
    """navtrain hours on ``cores`` and on Hydra-MDP's 112, and the speed-up per (scene, entry) over Hydra-MDP's run."""
    core_hours = cpu_s_per_scene * NAVTRAIN_TOKENS / 3600
    hydra_s_per_entry = HYDRA["days"] * 86400 * HYDRA["cores"] / (NAVTRAIN_TOKENS * HYDRA["entries"])
    return {"navtrain_core_hours": round(core_hours, 1), f"navtrain_hours_on_{cores}_cores": round(core_hours / cores, 2),
            "navtrain_hours_on_112_cores": round(core_hours / 112, 3),
            "hydra_mdp_hours_on_112_cores_4096": HYDRA["days"] * 24,
            "speedup_per_scene_entry_vs_hydra": round(hydra_s_per_entry / (cpu_s_per_scene / size), 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("bench_score_vocabulary"))
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--size", type=int, default=8192)
    parser.add_argument("--metric", default="epdms")
    parser.add_argument("--progress-mode", default="gen_gt")
    parser.add_argument("--rule", default="ztrs")
    parser.add_argument("--hz", type=int, choices=(2, 10), default=10, help="score the rollouts' 40 poses or their 2 Hz rows")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--export", default="gtrs", help="format to export afterwards ('' to skip)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from clear_data.labels.table import STAGE, TABLE
    from clear_data.tables import Dataset
    from pipelines import export, score_vocabulary

    args.work.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    root, took = prepare(args.work, args.logs, args.metric)
    took["import_s"] = import_vocabulary(args.work, root, args.size, args.hz)
    dataset = Dataset(root)
    config = score_vocabulary.ScoreVocabularyConfig(root, args.metric, args.progress_mode, args.size, rule=args.rule,
                                                    workers=args.workers, progress=False)
    setting = config.settings.name(args.size)
    for marker in dataset.markers(STAGE.name):
        if marker.shard.endswith(setting):
            (root / "_markers" / STAGE.name / f"{marker.shard}.json").unlink()
    summary = score_vocabulary.run(config)
    scenes = summary.scenes
    files = [p for p in dataset.files(TABLE) if f"setting={setting}" in str(p)]
    cpu = summary.cpu_s / max(scenes, 1)
    row = {"scenes": scenes, "entries": args.size, "hz": args.hz, "metric": args.metric, "progress_mode": args.progress_mode,
           "workers": args.workers, "wall_s": round(summary.jobs.seconds, 1),
           "scenes_per_s": round(scenes / max(summary.jobs.seconds, 1e-9), 3), "cpu_s_per_scene": round(cpu, 3),
           "cpu_ms_per_scene_entry": round(1e3 * cpu / args.size, 4),
           "peak_worker_rss_mb": round(summary.max_rss_mb or 0.0), "parent_peak_rss_mb":
               round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
           "table_bytes_per_scene": round(sum(p.stat().st_size for p in files) / max(scenes, 1)),
           **{k: round(v, 1) for k, v in took.items()}, **projection(cpu, args.size, os.cpu_count() or 1)}
    row["navtrain_table_gb"] = round(row["table_bytes_per_scene"] * NAVTRAIN_TOKENS / 1e9, 1)
    if args.export:
        start = time.perf_counter()
        done = export.run(export.ExportConfig(root, args.export, args.work / f"export_{args.export}", setting=setting,
                                              progress=False))
        row[f"export_{args.export}_s"] = round(time.perf_counter() - start, 1)
        size = sum((done.result.out / f).stat().st_size for f in done.result.files)
        row[f"export_{args.export}_bytes_per_scene"] = round(size / max(done.result.tokens, 1))
    row["load_avg"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    if args.json:
        print(json.dumps(row))
    else:
        print(summary.render())
        for key, value in row.items():
            print(f"  {key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
