"""v2 EPDMS vs v1 PDMS per candidate on one 2,016-candidate pool, same scene, same run.

    python -m pipelines.benchmarks.bench_epdms [--scene cbde2a0e65993ae3] [--n 2016] [--repeats 5] [--profile]

The pool tiles the scene's set_a candidates (../shared/conformance), every copy after the first
bent sideways by a growing N(0, 0.3 m) offset so that all are distinct. Both paths start from
the candidate poses: v1 ``score_candidates`` (reference + candidates simulated and scored) and
v2 ``score_candidates_v2`` (reference, human-filter trajectory and candidates; EC excluded,
it is a separate pairing step, timed on its own). Metric caches are built once, outside the
timing. CPU minimum over repeats is reported: on the shared 2-core machine trust the minimum.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import tempfile
from pathlib import Path

from pipelines.benchmarks._common import (  # before numpy: per-core timings
    SET_A,
    cpu_ms,
    ingest_set_a,
)

# isort: split

import numpy as np  # noqa: E402


def build(scene_token: str, n: int, work: Path):
    import pyarrow.parquet as pq

    from clear_data.maps.api import load_map_api
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.versions import EPDMS, PDMS

    dataset = ingest_set_a(work)
    scenes = pq.read_table(SET_A / "pdm_closed_v2.parquet", columns=["scene_token", "log_name"]).to_pylist()
    log_name = {r["scene_token"]: r["log_name"] for r in scenes}[scene_token]
    scene = log_scene_inputs(dataset, "synthetic", log_name, {scene_token})[0]
    map_api = load_map_api(dataset, scene.map_location)
    t1, _, (cache_v1, index_v1) = cpu_ms(lambda: PDMS.build_cache(scene, map_api), 1)
    t2, _, (cache_v2, index_v2) = cpu_ms(lambda: EPDMS.build_cache(scene, map_api), 1)
    candidates = pq.read_table(SET_A / "candidates.parquet").to_pydict()
    poses = np.stack([np.asarray(p) for p, t in zip(candidates["poses"], candidates["scene_token"]) if t == scene_token])
    pool = np.concatenate([poses] * (n // len(poses) + 1))[:n].copy()  # (n, 8, 3)
    rng = np.random.default_rng(0)
    pool[len(poses):, :, 1] += rng.normal(0, 0.3, (n - len(poses), 1)) * np.linspace(0.1, 1, 8)[None, :]
    print(f"scene {scene_token}: {len(cache_v2.drivable.tokens)} drivable polygons, "
          f"{len(cache_v2.observation.tokens)} objects, {len(cache_v2.observation.red_light_tokens)} red lights; "
          f"metric cache v1 {t1:.0f} ms, v2 {t2:.0f} ms (CPU)")
    return cache_v1, index_v1, cache_v2, index_v2, pool


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="cbde2a0e65993ae3")
    parser.add_argument("--n", type=int, default=2016)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args(argv)
    if not (SET_A / "expected_v2.parquet").is_file():
        print(f"{SET_A} not available")
        return 1
    from clear_data.pdm.scoring.batch import scoring_context
    from clear_data.pdm.scoring.evaluate import PreviousFrame, score_candidates, with_extended_comfort
    from clear_data.pdm.versions import EPDMS, PDMS

    with tempfile.TemporaryDirectory() as work:
        cache_v1, index_v1, cache_v2, index_v2, pool = build(args.scene, args.n, Path(work))
    context_v1 = scoring_context(cache_v1, index_v1)
    context_v2 = scoring_context(cache_v2, index_v2)
    v1 = lambda: score_candidates(PDMS, cache_v1, pool, context=context_v1)  # noqa: E731
    v2 = lambda: score_candidates(EPDMS, cache_v2, pool, context=context_v2)  # noqa: E731
    v1()
    scores = v2()  # warm caches (savgol operators, imports)
    rows = [(cpu_ms(v1, 1)[0], cpu_ms(v2, 1)[0]) for _ in range(args.repeats)]  # interleaved: same machine load
    t1, t2 = min(r[0] for r in rows), min(r[1] for r in rows)
    previous = PreviousFrame(scores.states[::-1].copy(), scores.time_us - 500_000)
    t_ec, _, _ = cpu_ms(lambda: with_extended_comfort(EPDMS, scores, previous), args.repeats)
    n = len(pool)
    print(f"v1 (pdms)  score_candidates {t1:8.1f} ms  = {1e3 * t1 / n:6.1f} us/candidate")
    print(f"v2 (epdms) score_candidates {t2:8.1f} ms  = {1e3 * t2 / n:6.1f} us/candidate  (human filter {'on' if scores.human_filter_applied else 'off'})")
    print(f"   ratio v2 / v1       {t2 / t1:8.2f}   (official v2: 63 ms/candidate)")
    print(f"EC pairing (with_extended_comfort) {t_ec:6.1f} ms for {n} candidates")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if args.profile:
        profile = cProfile.Profile()
        profile.runcall(v2)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
