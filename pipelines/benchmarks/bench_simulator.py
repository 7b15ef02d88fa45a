"""Time candidate interpolation + PDM simulation for one pool.

    python -m pipelines.benchmarks.bench_simulator [--n 2016] [--repeats 20] [--profile]

The pool tiles the set_a candidates of one scene (random unicycle rollouts when ../shared is
absent). Reports wall and CPU time, min and median; on a shared machine trust the CPU minimum.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time

from pipelines.benchmarks._common import SET_A  # before numpy: per-core timings

# isort: split

import numpy as np  # noqa: E402

from clear_data.pdm.records import EgoState  # noqa: E402
from clear_data.pdm.simulation.simulator import simulate  # noqa: E402
from clear_data.pdm.simulation.trajectory import candidate_poses, candidate_states  # noqa: E402


def set_a_pool(n: int, scene: str) -> tuple[np.ndarray, EgoState]:
    import pyarrow.parquet as pq

    cand = pq.read_table(SET_A / "candidates.parquet").to_pandas()
    row = pq.read_table(SET_A / "pdm_closed.parquet").to_pandas().set_index("scene_token").loc[scene]
    poses = np.stack([np.stack(p) for p in cand[cand.scene_token == scene].poses])
    ego = EgoState(
        np.asarray(row.initial_ego_rear_axle, dtype=np.float64),
        np.asarray(row.initial_ego_velocity, dtype=np.float32),
        np.asarray(row.initial_ego_acceleration, dtype=np.float32),
        int(row.initial_time_us),
    )
    return np.resize(poses, (n, 8, 3)), ego


def random_pool(n: int, seed: int = 0) -> tuple[np.ndarray, EgoState]:
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    speed, curv = rng.uniform(0.0, 20.0, n), rng.uniform(-0.15, 0.15, n)
    heading = curv[:, None] * speed[:, None] * t
    step = speed[:, None] * 0.5
    poses = np.stack([np.cumsum(step * np.cos(heading), 1), np.cumsum(step * np.sin(heading), 1), heading], -1)
    ego = EgoState(np.array([664012.35, 3997000.99, 0.3]), np.float32([10.0, 0.0]), np.float32([0.0, 0.0]), 1631000001623457)
    return poses, ego


def timed(fn, repeats: int) -> tuple[np.ndarray, np.ndarray]:
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return np.array(wall), np.array(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2016, help="candidates per pool")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--scene", default="4497cbcc88d4fb93", help="set_a scene whose candidates are tiled")
    parser.add_argument("--profile", action="store_true", help="print the cProfile top 15")
    args = parser.parse_args()

    poses, ego = set_a_pool(args.n, args.scene) if (SET_A / "candidates.parquet").is_file() else random_pool(args.n)
    for _ in range(3):  # warm caches and lazily built matrices
        simulate(candidate_poses(poses, ego), ego)
    steps = {
        "candidate_poses": lambda: candidate_poses(poses, ego),
        "candidate_states (all 11 columns)": lambda: candidate_states(poses, ego),
        "simulate": lambda ref=candidate_poses(poses, ego): simulate(ref, ego),
        "candidate_poses + simulate": lambda: simulate(candidate_poses(poses, ego), ego),
    }
    print(f"pool of {args.n} candidates, {args.repeats} repeats, load average {os.getloadavg()[0]:.2f}")
    for name, fn in steps.items():
        wall, cpu = timed(fn, args.repeats)
        print(f"  {name:36s} wall min {1e3 * wall.min():6.1f} ms  median {1e3 * np.median(wall):6.1f} ms"
              f"   cpu min {1e3 * cpu.min():6.1f} ms  median {1e3 * np.median(cpu):6.1f} ms")
    wall, cpu = timed(steps["candidate_poses + simulate"], args.repeats)
    print(f"  per candidate: {1e6 * cpu.min() / args.n:.1f} µs (cpu min)")
    if args.profile:
        profile = cProfile.Profile()
        profile.runcall(lambda: [steps["candidate_poses + simulate"]() for _ in range(5)])
        pstats.Stats(profile).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()
