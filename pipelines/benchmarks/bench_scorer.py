"""Time the v1 PDM scorer on one 2,016-proposal pool, stage by stage.

    python -m pipelines.benchmarks.bench_scorer [--scene cbde2a0e65993ae3] [--n 2016] [--repeats 7] [--profile]

The pool tiles the official simulated states of one set_a scene (../shared/conformance), the
copies shifted sideways by a growing N(0, 0.2 m) offset so that every proposal is distinct.
Per-scene work (drivable index, GT observation) is timed separately. CPU minimum over repeats
is reported with the load average: on the shared 2-core machine trust the minimum.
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

    from clear_data.geometry import ego_center_pose
    from clear_data.maps.api import load_map_api
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.cache.observation import gt_observation
    from clear_data.pdm.scoring.batch import ScoringContext
    from clear_data.pdm.spatial.drivable import build_drivable_map, index_drivable_map
    from clear_data.pdm.spatial.path import PDMPath

    dataset = ingest_set_a(work)
    pdm = {r["scene_token"]: r for r in pq.read_table(SET_A / "pdm_closed.parquet").to_pylist()}[scene_token]
    scene = log_scene_inputs(dataset, "synthetic", pdm["log_name"], {scene_token})[0]
    center = ego_center_pose(scene.ego_state(0).rear_axle)[:2]
    map_api = load_map_api(dataset, scene.map_location)
    t_index, _, index = cpu_ms(lambda: index_drivable_map(build_drivable_map(map_api, center), center), 3)
    t_obs, _, obs = cpu_ms(lambda: gt_observation(scene), 3)
    context = ScoringContext(obs, index, PDMPath.from_poses(np.asarray(pdm["centerline"])), tuple(pdm["route_lane_ids"]))
    sim = pq.read_table(SET_A / "simulated.parquet").to_pydict()
    states = np.stack([np.asarray(s) for s, t in zip(sim["simulated_states"], sim["scene_token"]) if t == scene_token])
    pool = np.concatenate([states] * (n // len(states) + 1))[:n].copy()
    rng = np.random.default_rng(0)
    pool[len(states):, :, :2] += rng.normal(0, 0.2, (n - len(states), 1, 2)) * np.linspace(0, 1, 41)[None, :, None]
    print(f"scene {scene_token}: {len(index.map.polygons)} drivable polygons, {len(obs.tokens)} objects; "
          f"per scene: drivable index {t_index:.1f} ms, GT observation {t_obs:.1f} ms (CPU)")
    return context, pool


def stages(context, pool, repeats: int) -> None:
    """The batch once, then each v1.1 sub-score on it: where a pool's scoring time goes."""
    from clear_data.pdm.scoring.areas import ego_areas
    from clear_data.pdm.scoring.batch import SimulatedBatch
    from clear_data.pdm.scoring.boxes import object_boxes, overlapping_pairs
    from clear_data.pdm.scoring.footprint import ego_footprint
    from clear_data.pdm.scoring.metrics.progress import ego_progress
    from clear_data.pdm.versions import PDMS

    obs = context.observation
    rows = []

    def stage(name, fn):
        best, median, out = cpu_ms(fn, repeats)
        rows.append((name, best, median))
        return out

    ego = stage("footprint", lambda: ego_footprint(pool))
    areas = stage("ego areas (points in polygons)", lambda: ego_areas(context.drivable, ego.coords, context.route_lane_ids))
    boxes = stage("object boxes", lambda: object_boxes(obs))
    pairs = stage("overlaps at t (broad + SAT)", lambda: overlapping_pairs(ego, obs, boxes))
    batch = SimulatedBatch(pool, context, ego, areas, boxes, pairs, PDMS.config.scorer, PDMS.config.proposal_sampling)
    stage("rear axle in intersection", lambda: batch.rear_axle_in_intersection)
    for sub in PDMS.sub_scores:
        stage(sub.name, lambda: sub.compute(batch))
    stage("progress", lambda: ego_progress(batch))
    for name, best, median in rows:
        print(f"  {name:34s} {best:7.1f} ms  (median {median:.1f})")
    print(f"  {'sum of stages':34s} {sum(r[1] for r in rows):7.1f} ms")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="cbde2a0e65993ae3")
    parser.add_argument("--n", type=int, default=2016)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args(argv)
    if not (SET_A / "simulated.parquet").is_file():
        print(f"{SET_A} not available")
        return 1
    from clear_data.pdm.scoring.evaluate import pool_scores
    from clear_data.pdm.versions import PDMS

    with tempfile.TemporaryDirectory() as work:
        context, pool = build(args.scene, args.n, Path(work))
    score = lambda: pool_scores(PDMS, pool, context)  # noqa: E731
    score()  # warm caches (savgol operators, imports)
    best, median, _ = cpu_ms(score, args.repeats)
    print(f"pool_scores (v1.1), {args.n} proposals: {best:.1f} ms CPU min, {median:.1f} ms median "
          f"(load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    stages(context, pool, args.repeats)
    if args.profile:
        profile = cProfile.Profile()
        profile.runcall(score)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(25)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
