"""Time the vocabulary build (k-means++ seeding + Lloyd) on synthetic expert futures.

    python -m pipelines.benchmarks.bench_vocabulary --n 100000 --sizes 4096 8192

Trajectories come from :func:`clear_data.trajectory.kinematic.sample_trajectories`. The machine's
load average is printed beside each figure: on a shared 2-core box BLAS threads contend and the
same build can take several times longer.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from clear_data.trajectory.kinematic import sample_trajectories
from clear_data.trajectory.vocabulary import KMeansConfig, build_vocabulary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--sizes", type=int, nargs="+", default=[4096, 8192])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-iter", type=int, default=KMeansConfig.max_iter)
    parser.add_argument("--json", action="store_true", help="one JSON line per size")
    args = parser.parse_args(argv)

    sample = sample_trajectories(args.n, seed=args.seed)
    for size in args.sizes:
        load0 = os.getloadavg()[0]
        start = time.perf_counter()
        vocab = build_vocabulary(sample.poses, KMeansConfig(size=size, seed=args.seed, max_iter=args.max_iter))
        total = time.perf_counter() - start
        row = {
            "n": args.n, "size": size, "seconds": round(total, 2), "seeding_s": round(vocab.seconds[0], 2),
            "lloyd_s": round(vocab.seconds[1], 2), "iterations": vocab.iterations, "converged": vocab.converged,
            "mean_sq_dist_m2": round(vocab.inertia / args.n, 4), "min_cluster": int(vocab.cluster_size.min()),
            "max_cluster": int(vocab.cluster_size.max()), "load_avg": [round(load0, 2), round(os.getloadavg()[0], 2)],
        }
        if args.json:
            print(json.dumps(row))
        else:
            print(f"K={size}: {total:.1f} s for {args.n} trajectories (seeding {vocab.seconds[0]:.1f} s, "
                  f"{vocab.iterations} Lloyd iterations {vocab.seconds[1]:.1f} s, converged={vocab.converged}); "
                  f"mean sq. distance {row['mean_sq_dist_m2']} m², cluster sizes {row['min_cluster']}..{row['max_cluster']}; "
                  f"load average {row['load_avg'][0]} → {row['load_avg'][1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
