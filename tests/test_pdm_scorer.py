"""The v1 scorer against the official NAVSIM v1.1 scores of every set_a candidate (../shared/conformance).

Inputs are the official simulated states (simulated.parquet), the cached centreline and route
lanes (pdm_closed.parquet) and our own GT observation and drivable map built from the ingested
logs and maps. EP uses the reference's masked progress from expected.parquet, as the official
evaluation pairs [PDM-Closed, candidate].
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from clear_data.geometry import ego_center_pose
from clear_data.maps.api import load_map_api
from clear_data.pdm.cache.inputs import log_scene_inputs
from clear_data.pdm.cache.observation import gt_observation
from clear_data.pdm.scoring.aggregate import ep_v1, multiplicative_product
from clear_data.pdm.scoring.batch import ScoringContext, build_batch
from clear_data.pdm.scoring.evaluate import proposal_scores
from clear_data.pdm.scoring.metrics.comfort import comfort_checks
from clear_data.pdm.scoring.metrics.progress import ego_progress
from clear_data.pdm.spatial.drivable import build_drivable_map, index_drivable_map, points_in_polygons
from clear_data.pdm.spatial.path import PDMPath
from clear_data.pdm.versions import PDMS

SPLIT = "synthetic"


def _nested(column) -> list[np.ndarray]:
    return [np.asarray(v, dtype=np.float64) for v in column.to_pylist()]


@pytest.fixture(scope="module")
def conformance(set_a, set_a_dataset):
    """Per scene: (context, states (N, 41, 11), expected rows as dict of arrays)."""
    expected = pq.read_table(set_a / "expected.parquet").to_pydict()
    simulated = pq.read_table(set_a / "simulated.parquet")
    pdm = pq.read_table(set_a / "pdm_closed.parquet").to_pylist()
    states_of = dict(zip(zip(simulated["scene_token"].to_pylist(), simulated["candidate_id"].to_pylist()),
                         _nested(simulated["simulated_states"])))
    scenes = {}
    for row in pdm:
        inputs = {s.token: s for s in log_scene_inputs(set_a_dataset, SPLIT, row["log_name"], {row["scene_token"]})}
        scene = inputs[row["scene_token"]]
        center = ego_center_pose(scene.ego_state(0).rear_axle)[:2]
        dmap = build_drivable_map(load_map_api(set_a_dataset, scene.map_location), center)
        context = ScoringContext(gt_observation(scene), index_drivable_map(dmap, center),
                                 PDMPath.from_poses(np.asarray(row["centerline"])), tuple(row["route_lane_ids"]))
        scenes[row["scene_token"]] = (scene, context, dmap)
    out = []
    tokens = np.asarray(expected["scene_token"])
    for token, (scene, context, dmap) in scenes.items():
        rows = np.flatnonzero(tokens == token)
        exp = {k: np.asarray(v)[rows] for k, v in expected.items()}
        states = np.stack([states_of[(token, int(c))] for c in exp["candidate_id"]])
        out.append((token, context, dmap, states, exp))
    return out


def paired(states, context, reference_masked) -> SimpleNamespace:
    """v1.1 scores of simulated states, EP paired with a reference of masked progress ``reference_masked`` (N,)."""
    batch = build_batch(states, context)
    r = proposal_scores(PDMS, batch)
    values = {name: result.value for name, result in r.items()}
    progress = ego_progress(batch)
    values["ep"] = ep_v1(progress, multiplicative_product(values, PDMS.multiplicative), reference_masked)
    return SimpleNamespace(**values, pdms=PDMS.aggregate(values), progress_raw=progress, collision_token=r["nc"].token,
                           collision_time_idx=r["nc"].step, ttc_time_idx=r["ttc"].step, off_road_time_idx=r["dac"].step)


@pytest.fixture(scope="module")
def scored(conformance):
    results = []
    for token, context, _, states, exp in conformance:
        reference = exp["progress_raw_pdm"] * exp["pdmc_nc"] * exp["pdmc_dac"]
        results.append((token, paired(states, context, reference), exp))
    return results


def _gather(scored, mine, theirs):
    return (np.concatenate([getattr(r, mine) for _, r, _ in scored]),
            np.concatenate([e[theirs] for _, _, e in scored]))


def test_all_candidates_present(scored):
    assert sum(len(e["nc"]) for _, _, e in scored) == 2078


@pytest.mark.parametrize("metric", ["nc", "dac", "ttc", "comfort", "ddc"])
def test_multiplicative_and_weighted_metrics_match_exactly(scored, metric):
    mine, official = _gather(scored, metric, metric)
    mismatches = np.flatnonzero(mine != official)
    assert len(mismatches) == 0, f"{metric}: {len(mismatches)} of {len(mine)} differ, e.g. rows {mismatches[:10]}"


@pytest.mark.parametrize("metric", ["ep", "pdms"])
def test_ep_and_pdms_match(scored, metric):
    mine, official = _gather(scored, metric, metric)
    np.testing.assert_allclose(mine, official, rtol=0, atol=1e-6)


def test_raw_progress_matches(scored):
    mine, official = _gather(scored, "progress_raw", "progress_raw_pred")
    np.testing.assert_allclose(mine, official, rtol=0, atol=1e-9)


@pytest.mark.parametrize("mine,theirs", [("collision_time_idx", "collision_time_idx"), ("ttc_time_idx", "ttc_time_idx")])
def test_infraction_times_match(scored, mine, theirs):
    a, b = _gather(scored, mine, theirs)
    assert np.array_equal(a, b), f"{mine}: {np.sum(a != b)} differ"


def test_provenance_is_consistent(scored):
    for _, m, _ in scored:
        assert np.array_equal(np.isfinite(m.collision_time_idx), m.nc < 1)
        assert np.array_equal(m.collision_token != "", m.nc < 1)
        assert np.array_equal(np.isfinite(m.ttc_time_idx), m.ttc < 1)
        assert np.array_equal(np.isfinite(m.off_road_time_idx), m.dac < 1)


def test_scores_are_deterministic(conformance):
    token, context, _, states, exp = conformance[0]
    reference = exp["progress_raw_pdm"] * exp["pdmc_nc"] * exp["pdmc_dac"]
    a = paired(states, context, reference)
    b = paired(states.copy(), context, reference)
    for name in ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms", "progress_raw"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


def test_points_in_polygons_equals_shapely(conformance):
    """Random, vertex, near-vertex and edge-midpoint points: identical to shapely contains_xy."""
    rng = np.random.default_rng(7)
    for token, context, dmap, states, _ in conformance[:6]:
        center = states[0, 0, :2]
        vertices = np.concatenate([shapely.get_coordinates(p) for p in dmap.polygons])
        points = np.concatenate([
            center + rng.uniform(-140, 140, (20000, 2)),  # includes points off the classified grid
            vertices, vertices + rng.normal(0, 1e-7, vertices.shape), 0.5 * (vertices[1:] + vertices[:-1]),
            states[..., :2].reshape(-1, 2),
        ])
        mine = points_in_polygons(context.drivable, points)
        official = np.stack([shapely.contains_xy(p, points[:, 0], points[:, 1]) for p in dmap.polygons])
        assert np.array_equal(mine, official), f"{token}: {np.sum(mine != official)} point/polygon pairs differ"


def test_centerline_projection_equals_shapely(conformance):
    rng = np.random.default_rng(3)
    for _, context, _, states, _ in conformance:
        path = context.centerline
        v = path.states[:, :2]
        points = np.concatenate([v, 0.5 * (v[1:] + v[:-1]), v + rng.normal(0, 2.0, v.shape),
                                 rng.uniform(v.min(0) - 20, v.max(0) + 20, (2000, 2)), states[:, [0, -1], :2].reshape(-1, 2)])
        official = shapely.line_locate_point(path.linestring, shapely.points(points))
        assert path.project(points).tobytes() == official.tobytes()


def test_comfort_operators_agree_with_scipy(conformance):
    """The matrix form of savgol_filter gives the same six verdicts as SciPy itself on every candidate."""
    from scipy.signal import savgol_filter

    import clear_data.pdm.scoring.metrics.comfort as c

    def scipy_checks(states):
        t = np.arange(states.shape[1]) * 0.1
        r8 = lambda v: np.round(v, 8)  # noqa: E731
        acc = lambda s, w: r8(savgol_filter(s, w, 2, axis=-1))  # noqa: E731
        der = lambda y, d, p, w: savgol_filter(y, w, p, deriv=d, delta=np.diff(t).mean(), axis=-1)  # noqa: E731
        ax, ay, h = states[..., 5], states[..., 6], c.phase_unwrap(states[..., 2])
        vals = [acc(ax, 41), acc(ay, 41), r8(der(acc(np.hypot(ax, ay), 8), 1, 2, 41)), r8(der(acc(ax, 8), 1, 2, 41)),
                r8(der(h, 2, 3, 5)), r8(der(h, 1, 2, 5))]
        bounds = [(c.MIN_LON_ACCEL, c.MAX_LON_ACCEL), (-c.MAX_ABS_LAT_ACCEL, c.MAX_ABS_LAT_ACCEL),
                  (-c.MAX_ABS_MAG_JERK, c.MAX_ABS_MAG_JERK), (-c.MAX_ABS_LON_JERK, c.MAX_ABS_LON_JERK),
                  (-c.MAX_ABS_YAW_ACCEL, c.MAX_ABS_YAW_ACCEL), (-c.MAX_ABS_YAW_RATE, c.MAX_ABS_YAW_RATE)]
        return np.stack([np.all((v > lo) & (v < hi), axis=-1) for v, (lo, hi) in zip(vals, bounds)], axis=-1)

    states = np.concatenate([s for _, _, _, s, _ in conformance])
    assert np.array_equal(comfort_checks(states, np.arange(41) * 0.1), scipy_checks(states))


def test_single_sample_track_is_present_at_every_step(conformance):
    """a12: a pedestrian annotated only at +2.0 s sits at that pose in all 51 maps."""
    for token, context, _, _, _ in conformance:
        if token != "f1b5a813cee9dd67":
            continue
        obs = context.observation
        assert obs.num_steps == 51
        always = obs.present.all(axis=0)
        ped = always & (obs.category == "pedestrian")
        assert ped.any()
        a = int(np.flatnonzero(ped)[0])
        assert np.all(obs.x[:, a] == obs.x[0, a]) and np.all(obs.heading[:, a] == obs.heading[0, a])
        assert not obs.present.all(axis=0).all(), "tracks that appear later must be absent at t = 0"
        return
    pytest.fail("scene f1b5a813cee9dd67 missing from the conformance set")
