"""End-to-end PDMS cost on synthetic scenes (a benchmark script, not a test).

    python -m pipelines.benchmarks.bench_pdms [--logs 4] [--scenes 12] [--pool 2016]

Per scene: the metric cache (PDM-Closed + drivable map + GT observation) and one full pool of
``--pool`` candidates simulated and scored (the official pairing). Timings are process CPU
seconds, i.e. per core, the median over scenes of the best of ``--repeats``; the official figures
measured on this machine class (shared/PERFORMANCE.md) are printed beside them as ratios.

The drivable index classifies its grid lazily, so building the scoring context is cheap and the
first pool scored on a scene pays for the tiles its points touch ("whole pool"); a second pool on
the same context finds them classified ("memoised").
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

OFFICIAL_MS_PER_CANDIDATE = 22.0  # v1.1 pdm_score per candidate
OFFICIAL_POOL_S = 7.2  # one batched official simulate+score call over a 2,016 pool
OFFICIAL_CACHE_S = 0.2  # official metric cache per scene


def _cpu(fn, repeats: int = 1):
    """Best process CPU time of ``repeats`` calls, and the last result."""
    best = np.inf
    for _ in range(repeats):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def main() -> None:
    from clear_data.maps.api import load_map_api
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.scoring.batch import scoring_context
    from clear_data.pdm.scoring.evaluate import reference_poses, score_candidates
    from clear_data.pdm.simulation.simulator import simulate_batches
    from clear_data.pdm.simulation.trajectory import candidate_poses
    from clear_data.pdm.versions import PDMS
    from clear_data.tables import Dataset
    from clear_data.trajectory.kinematic import sample_trajectories
    from pipelines.ingest import IngestConfig
    from pipelines.ingest import run as ingest
    from pipelines.synth import SynthConfig
    from pipelines.synth import run as synth

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--scenes", type=int, default=12, help="scenes to time (spread over the logs)")
    parser.add_argument("--pool", type=int, default=2016)
    parser.add_argument("--repeats", type=int, default=3, help="timings are the best of this many runs")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_pdms_"))
    try:
        synth(SynthConfig(out=root / "world", logs=args.logs, seed=3, images=False))
        ingest(IngestConfig(root / "world" / "navsim_logs", root / "world" / "maps", root / "ds", progress=False))
        dataset = Dataset(root / "ds")
        scenes = [s for p in dataset.files("scenes") for s in log_scene_inputs(dataset, p.parent.name[6:], p.stem)]
        scenes = scenes[:: max(1, len(scenes) // args.scenes)][: args.scenes]
        pool = sample_trajectories(args.pool, seed=0).poses  # (N, 8, 3) varied maneuvers
        rows = []
        R = args.repeats
        for scene in scenes:
            map_api = load_map_api(dataset, scene.map_location)
            t_cache, (cache, _) = _cpu(lambda: PDMS.build_cache(scene, map_api), R)
            t_sim, _ = _cpu(lambda: simulate_batches([reference_poses(cache, PDMS), candidate_poses(pool, cache.ego)], cache.ego), R)
            t_ctx = t_first = np.inf
            for _ in range(R):  # a fresh context each time: the first pool classifies the tiles it touches
                t_c, context = _cpu(lambda: scoring_context(cache))
                t_f, _ = _cpu(lambda: score_candidates(PDMS, cache, pool, context=context))
                t_ctx, t_first = min(t_ctx, t_c), min(t_first, t_f)
            t_memo, _ = _cpu(lambda: score_candidates(PDMS, cache, pool, context=context), R)
            rows.append((t_cache, t_ctx, t_sim, t_first, t_memo))
        cache_s, ctx_s, sim_s, total_s, memo_s = np.median(np.asarray(rows), axis=0)
        per_cand_ms = 1e3 * (ctx_s + total_s) / args.pool
        print(f"{len(rows)} scenes, pool of {args.pool} candidates, CPU seconds per core (median over scenes, best of {R})")
        print(f"  metric cache per scene:            {cache_s * 1e3:7.1f} ms   (official {OFFICIAL_CACHE_S * 1e3:.0f} ms: "
              f"{OFFICIAL_CACHE_S / cache_s:.1f}x faster)")
        print(f"  scoring context (index build):     {ctx_s * 1e3:7.1f} ms per scene (tiles are classified during scoring)")
        print(f"  simulation (pool + reference):     {sim_s * 1e3:7.1f} ms per pool")
        print(f"  simulation + scoring, first pool:  {total_s * 1e3:7.1f} ms per pool (incl. classifying the tiles it touches)")
        print(f"  simulation + scoring, memoised:    {memo_s * 1e3:7.1f} ms per pool (another pool, same context)")
        print(f"  whole pool incl. context:          {(ctx_s + total_s) * 1e3:7.1f} ms = {per_cand_ms:.3f} ms per candidate, "
              f"{1e3 / per_cand_ms:.0f} candidates/s per core")
        print(f"  vs official: {OFFICIAL_MS_PER_CANDIDATE / per_cand_ms:.0f}x per-candidate pdm_score, "
              f"{OFFICIAL_POOL_S / (ctx_s + total_s):.0f}x the batched official pool call")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
