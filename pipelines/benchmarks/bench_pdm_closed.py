"""Time PDM-Closed per scene on the set_a scenes, stage by stage.

    python -m pipelines.benchmarks.bench_pdm_closed [--version navsim_v1] [--repeats 7] [--profile]

The drivable map and its index are built outside the timed call (the metric cache shares them
with candidate scoring); their cost is printed separately. CPU minimum over repeats, per scene,
averaged over scenes; on the shared 2-core machine trust the minimum.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import tempfile
import time
from pathlib import Path

from pipelines.benchmarks._common import (  # before numpy: per-core timings
    SET_A,
    cpu_ms,
    ingest_set_a,
)

# isort: split

import numpy as np  # noqa: E402


def _scenes(work: Path):
    import pyarrow.parquet as pq

    from clear_data.geometry import ego_center_pose
    from clear_data.maps.api import load_map_api
    from clear_data.pdm.cache.inputs import log_scene_inputs
    from clear_data.pdm.spatial.drivable import build_drivable_map, index_drivable_map

    dataset = ingest_set_a(work)
    logs = sorted(set(pq.read_table(SET_A / "pdm_closed.parquet")["log_name"].to_pylist()))
    out = []
    for scene in [s for log in logs for s in log_scene_inputs(dataset, "synthetic", log)]:
        map_api = load_map_api(dataset, scene.map_location)
        center = ego_center_pose(scene.ego_state(0).rear_axle)[:2]
        drivable = build_drivable_map(map_api, center)
        out.append((scene, map_api, drivable, index_drivable_map(drivable, center)))
    return out


def _stages(scene, map_api, drivable, index, version) -> dict[str, float]:
    """One PDM-Closed call split into its stages (same calls as ``pdm_closed.plan``)."""
    from clear_data.pdm.closed import proposals as prop
    from clear_data.pdm.closed.centerline import centerline_lanes, discrete_centerline, starting_lane
    from clear_data.pdm.closed.forecast import closed_observation
    from clear_data.pdm.closed.route import correct_route, load_route
    from clear_data.pdm.scoring.batch import ScoringContext
    from clear_data.pdm.simulation.simulator import simulate
    from clear_data.pdm.spatial.path import PDMPath

    times: dict[str, float] = {}
    clock = [time.process_time()]

    def lap(name: str) -> None:
        now = time.process_time()
        times[name] = 1e3 * (now - clock[0])
        clock[0] = now

    idm, ego = version.config.idm, scene.ego_state(0)
    route = load_route(map_api, correct_route(map_api, load_route(map_api, scene.route), ego.rear_axle))
    lap("route correction")
    observation = closed_observation(scene, map_api, route, idm.map_radius_m)
    lap("constant-velocity observation")
    start = starting_lane(map_api, route, drivable, ego.rear_axle)
    centerline = PDMPath.from_poses(discrete_centerline(map_api, centerline_lanes(map_api, route, start)))
    batch = prop.PathBatch.of([centerline] + [centerline.parallel(o) for o in idm.lateral_offsets_m])
    lap("starting lane, Dijkstra, paths")
    targets = prop.target_velocities(float(map_api.lanes.speed_limit[start]), idm)
    s0 = prop.initial_progress(batch, ego.rear_axle)
    search = prop.leader_search(batch, s0, float(targets.max()), observation, 50, 50)
    lap("leader search (corridors, projections)")
    rollout = prop.unroll(batch, s0, float(ego.velocity[0]), targets, observation, search, idm, 40, 50)
    lap("IDM unroll, 15 × 40 steps")
    simulated = simulate(rollout.poses[:, :41], ego)
    lap("simulation, 15 proposals")
    context = ScoringContext(observation.observation, index, centerline, route.lane_ids, observation.collided_tokens)
    scores = version.proposal_scorer(simulated, context)
    lap("internal scoring, 15 proposals")
    prop.extend(rollout, int(np.argmax(scores)), batch, targets, observation, search, idm, 40, 50)
    lap("extension to 5 s")
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--version", default="pdms", help="pdms (NAVSIM v1.1) or epdms (NAVSIM v2)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args(argv)
    if not (SET_A / "pdm_closed.parquet").is_file():
        print(f"{SET_A} not available")
        return 1
    from clear_data.pdm.closed.planner import pdm_closed_trajectory
    from clear_data.pdm.spatial.drivable import index_drivable_map
    from clear_data.pdm.versions import metric_version

    version = metric_version(args.version)
    config = version.config
    with tempfile.TemporaryDirectory() as work:
        scenes = _scenes(Path(work))
    t_index = np.mean([cpu_ms(lambda: index_drivable_map(d, ego_xy(s)), 1)[0] for s, _, d, _ in scenes])
    totals, stage_best = [], {}
    for scene, map_api, drivable, index in scenes:
        pdm_closed_trajectory(scene, map_api, drivable, config, version.proposal_scorer, drivable_index=index)  # warm
        best, _, _ = cpu_ms(lambda: pdm_closed_trajectory(scene, map_api, drivable, config, version.proposal_scorer, drivable_index=index), args.repeats)
        totals.append(best)
        for _ in range(args.repeats):
            for name, ms in _stages(scene, map_api, drivable, index, version).items():
                stage_best.setdefault(scene.token, {})[name] = min(stage_best.get(scene.token, {}).get(name, np.inf), ms)
    print(f"{args.version}: pdm_closed_trajectory {np.mean(totals):.1f} ms per scene (CPU min over {args.repeats}, mean over "
          f"{len(scenes)} scenes, max {np.max(totals):.1f}); drivable index, built once per scene outside: {t_index:.1f} ms "
          f"(load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    for name in next(iter(stage_best.values())):
        print(f"  {name:40s} {np.mean([s[name] for s in stage_best.values()]):6.2f} ms")
    if args.profile:
        profile = cProfile.Profile()
        for scene, map_api, drivable, index in scenes:
            profile.runcall(pdm_closed_trajectory, scene, map_api, drivable, config, version.proposal_scorer, drivable_index=index)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(25)
    return 0


def ego_xy(scene) -> np.ndarray:
    from clear_data.geometry import ego_center_pose

    return ego_center_pose(scene.ego_state(0).rear_axle)[:2]


if __name__ == "__main__":
    raise SystemExit(main())
