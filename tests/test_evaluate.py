"""`clear-data evaluate`: official scores reproduced per token, NAVSIM's CSV, named errors, the leaderboard pickle."""

from __future__ import annotations

import json
import pickle
import sys
import types
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from clear_data.evaluation.navsim_pickle import SubmissionMeta, read_navsim_pickle
from clear_data.evaluation.results import REPORTS
from clear_data.evaluation.submission import Submission, write_submission
from clear_data.pdm.versions import METRICS
from clear_data.tables import load_schema
from pipelines.cli import main as cli

PDMS_HEADER = ",token,valid,no_at_fault_collisions,drivable_area_compliance,ego_progress,time_to_collision_within_bound," \
              "comfort,driving_direction_compliance,score"
EPDMS_HEADER = ",token,valid,no_at_fault_collisions,drivable_area_compliance,driving_direction_compliance," \
               "traffic_light_compliance,ego_progress,time_to_collision_within_bound,lane_keeping,history_comfort," \
               "two_frame_extended_comfort,score"


def _agent(candidates_path, candidate_id: int, path) -> Submission:
    """NAVSIM's 'one agent per candidate_id' of the conformance sets: candidate k of every scene that has one."""
    table = pq.read_table(candidates_path, columns=["scene_token", "candidate_id", "poses"]).to_pandas()
    rows = table[table.candidate_id == candidate_id]
    submission = Submission(rows.scene_token.to_numpy(), np.stack([np.stack(p) for p in rows.poses]))
    write_submission(submission, path)
    return submission


def _evaluate(dataset, submission, out, *extra) -> int:
    return cli(["evaluate", "--dataset", str(dataset), "--submission", str(submission), "--out", str(out), *extra])


def _csv(path):
    import pandas as pd

    return pd.read_csv(path, index_col=0)


def _official(path, candidate_id):
    frame = pq.read_table(path).to_pandas()
    return frame[frame.candidate_id == candidate_id].set_index("scene_token").sort_index()


def _agrees(ours, official_frames, metric) -> None:
    """Every sub-score and the score of every token equal one of the official runs (to 1e-9; NaN = NaN)."""
    rows = ours.iloc[:-1].set_index("token").sort_index()
    for ours_col, navsim in REPORTS[metric].columns:
        agree = np.zeros(len(rows), dtype=bool)
        for official in official_frames:
            assert list(official.index) == list(rows.index)
            agree |= np.isclose(rows[navsim].to_numpy(float), official[ours_col].to_numpy(float), rtol=0, atol=1e-9,
                                equal_nan=True)
        assert agree.all(), (navsim, rows.index[~agree].tolist())


# -- against the official scores -------------------------------------------------------------------
@pytest.mark.parametrize("metric", ["pdms", "epdms"])
def test_set_a_expert_agent_matches_official(set_a, set_a_dataset, tmp_path, metric):
    """Candidate 0 of set_a is the expert in all 14 scenes; v2 pairs EC across the 3 scenes of log a09."""
    src = tmp_path / "expert.parquet"
    _agent(set_a / "candidates.parquet", 0, src)
    assert _evaluate(set_a_dataset.root, src, tmp_path / "out", "--metric", metric) == 0
    ours = _csv(tmp_path / "out" / f"{metric}.csv")
    official = _official(set_a / ("expected.parquet" if metric == "pdms" else "expected_v2.parquet"), 0)
    _agrees(ours, [official], metric)
    if metric == "epdms":
        assert ours["two_frame_extended_comfort"].iloc[:-1].notna().sum() == official["ec"].notna().sum() == 2
    summary = json.loads((tmp_path / "out" / f"{metric}_summary.json").read_text())
    assert summary["tokens"] == summary["valid"] == 14 and summary["failed"] == []
    assert summary["score"] == pytest.approx(official[metric].mean(), abs=1e-9)


@pytest.fixture(scope="module")
def set_c_dataset(set_c, tmp_path_factory):
    from clear_data.tables import Dataset
    from pipelines.ingest import IngestConfig, run

    out = tmp_path_factory.mktemp("set_c_evaluate") / "ds"
    assert run(IngestConfig(set_c / "navsim_logs", set_c / "maps", out, progress=False)).exit_code == 0
    return Dataset(out)


@pytest.mark.parametrize("metric", ["pdms", "epdms"])
def test_set_c_fixed_agent_matches_official(set_c, set_c_dataset, tmp_path, metric):
    """Candidate 9100000 (a line aimed at a static object) in 12 scenes of one log: failures, EC = 0 on 10 of them."""
    src = tmp_path / "agent.parquet"
    _agent(set_c / "candidates.parquet", 9100000, src)
    assert _evaluate(set_c_dataset.root, src, tmp_path / "out", "--metric", metric, "--workers", "2") == 0
    ours = _csv(tmp_path / "out" / f"{metric}.csv")
    names = ("expected_portable.parquet",) if metric == "pdms" else ("expected_v2_portable.parquet",)  # README: the portable arithmetic
    _agrees(ours, [_official(set_c / n, 9100000) for n in names], metric)
    assert ours["score"].iloc[:-1].gt(0).any()  # not only zeros
    if metric == "epdms":
        assert ours["two_frame_extended_comfort"].iloc[:-1].notna().sum() == 10


# -- the output contract (synthetic world, no ../shared needed) ----------------------------------
@pytest.fixture(scope="module")
def expert(world_dataset, tmp_path_factory):
    """The expert futures of 6 consecutive scenes of one log, as a submission table."""
    scenes = world_dataset.read("scenes", columns=["scene_token", "log_name", "timestamp_us", "future_poses"]).to_pylist()
    log = sorted({s["log_name"] for s in scenes})[0]
    rows = sorted((s for s in scenes if s["log_name"] == log), key=lambda s: s["timestamp_us"])[:6]
    submission = Submission(np.array([r["scene_token"] for r in rows], dtype=object),
                            np.array([r["future_poses"] for r in rows], dtype=np.float64))
    path = tmp_path_factory.mktemp("expert") / "expert.parquet"
    write_submission(submission, path)
    return submission, path


def test_navsim_csv_columns_average_row_and_summary(world_dataset, expert, tmp_path, capsys):
    import pandas as pd

    submission, src = expert
    for metric, header in (("pdms", PDMS_HEADER), ("epdms", EPDMS_HEADER)):
        out = tmp_path / metric
        assert _evaluate(world_dataset.root, src, out, "--metric", metric) == 0
        assert sorted(p.name for p in out.iterdir()) == sorted([f"{metric}.csv", f"{metric}_scores.parquet",
                                                                f"{metric}_summary.json"])
        text = (out / f"{metric}.csv").read_text()
        assert text.splitlines()[0] == header
        frame = _csv(out / f"{metric}.csv")
        assert len(frame) == len(submission) + 1 and frame["token"].iloc[-1] == REPORTS[metric].average_token
        rows = frame.iloc[:-1]
        assert rows["valid"].astype(str).eq("True").all() and sorted(rows["token"]) == sorted(submission.scene_token)
        means = rows.drop(columns=["token", "valid"]).astype(float).mean(skipna=True)
        np.testing.assert_allclose(frame.iloc[-1][means.index].astype(float), means, rtol=0, atol=1e-15)
        # byte for byte what NAVSIM's pandas code writes for these rows
        navsim = rows.copy()
        average = navsim.drop(columns=["token", "valid"]).mean(skipna=True).astype(object)
        average["token"], average["valid"] = REPORTS[metric].average_token, navsim["valid"].all()
        navsim = navsim.astype({"valid": object})
        navsim.loc[len(navsim)] = average
        assert navsim.to_csv() == text
        summary = json.loads((out / f"{metric}_summary.json").read_text())
        assert summary["score"] == pytest.approx(means["score"]) and summary["not_submitted"] > 0
        scores = pq.read_table(out / f"{metric}_scores.parquet")
        assert scores.schema.names == load_schema(f"scores_{metric}").names
        np.testing.assert_allclose(np.sort(scores[metric].to_numpy()), np.sort(rows["score"].to_numpy(float)))
        assert pd.notna(summary["averages"]["score"])
    epdms = _csv(tmp_path / "epdms" / "epdms.csv").iloc[:-1]
    assert epdms["two_frame_extended_comfort"].notna().sum() == len(submission) - 1  # consecutive: all but the first paired


def test_a_token_whose_scene_failed_its_metric_cache_is_an_invalid_row_and_exit_code_1(world_dataset, expert, tmp_path,
                                                                                      monkeypatch, capsys):
    """README: such a token is a row with ``valid`` False and NaN (empty) scores, as in NAVSIM; the averages skip
    it; the summary names it; the exit code is 1."""
    import shutil

    from clear_data.errors import SceneError
    from clear_data.pdm.versions import MetricVersion
    from clear_data.tables import Dataset

    submission, src = expert
    bad = str(submission.scene_token[2])
    root = tmp_path / "ds"
    shutil.copytree(world_dataset.root, root)
    for stage in ("metric_cache_v1", "metric_cache_v2"):  # built afresh below, with one scene failing
        for marker in Dataset(root).markers(stage):
            Dataset(root).retract(stage, marker.shard)
    build = MetricVersion.build_cache

    def failing(self, scene, map_api):
        if scene.token == bad:
            raise SceneError(scene.token, "route not on the map (test)")
        return build(self, scene, map_api)

    monkeypatch.setattr(MetricVersion, "build_cache", failing)
    out = tmp_path / "out"
    assert _evaluate(root, src, out, "--metric", "pdms") == 1
    assert "1 tokens not scored" in capsys.readouterr().out
    frame = _csv(out / "pdms.csv")
    rows, average = frame.iloc[:-1].set_index("token"), frame.iloc[-1]
    assert rows["valid"].astype(str).to_dict() == {str(t): str(t != bad) for t in submission.scene_token}
    assert rows.loc[bad].drop("valid").isna().all() and rows.drop(index=bad).drop(columns="valid").notna().all().all()
    assert str(average["valid"]) == "False"
    assert float(average["score"]) == pytest.approx(rows.drop(index=bad)["score"].astype(float).mean(), abs=1e-15)
    summary = json.loads((out / "pdms_summary.json").read_text())
    assert summary["tokens"] == len(submission) and summary["valid"] == len(submission) - 1
    assert [f["token"] for f in summary["failed"]] == [bad] and "route not on the map" in summary["failed"][0]["error"]


def test_report_columns_cover_every_metric_column():
    for name, version in METRICS.items():
        assert sorted(ours for ours, _ in REPORTS[name].columns) == sorted(version.columns)


def test_default_out_is_under_the_dataset(tmp_path):
    from pipelines.evaluate import EvaluateConfig

    assert EvaluateConfig(tmp_path, tmp_path / "runs" / "plan_a.parquet").out_dir == tmp_path / "evaluations" / "plan_a"


# -- refused submissions -----------------------------------------------------------------------
def _write_raw(path, tokens, poses):
    pq.write_table(pa.table({"scene_token": pa.array(tokens, pa.string()),
                             "poses": pa.array(poses, pa.list_(pa.list_(pa.float64())))}), path)


@pytest.mark.parametrize("case, message, field", [
    ("nan", "pose 2 (t = 1.5 s) is", "poses"),
    ("inf", "pose 2 (t = 1.5 s) is", "poses"),
    ("count", "poses must be 8 x [x, y, heading], got 7 poses", "poses"),
    ("width", "poses must be 8 x [x, y, heading], got 8 poses of widths [2, 3]", "poses"),
    ("unknown", "unknown scene token", "scene_token"),
    ("duplicate", "appears more than once", "scene_token"),
    ("column", "missing column", "poses"),
    ("pickle_shape", "poses must be (8, 3) [x, y, heading], got shape (6, 3)", "poses"),
    ("pickle_sampling", "evaluation needs", "trajectory_sampling"),
    ("pickle_seeds", "must be a list of one token", "predictions"),
])
def test_bad_submission_is_one_named_line_and_nothing_is_written(world_dataset, expert, tmp_path, capsys, case, message,
                                                                 field):
    submission, _ = expert
    tokens = [str(t) for t in submission.scene_token[:3]]
    poses = [p.tolist() for p in submission.poses[:3]]
    bad_scene = tokens[1]
    src = tmp_path / "bad.parquet"
    if case in ("nan", "inf"):
        poses[1][2][0] = float(case)
    elif case == "count":
        poses[1] = poses[1][:7]
    elif case == "width":
        poses[1][4] = poses[1][4][:2]
    elif case == "unknown":
        tokens[1] = bad_scene = "ffffffffffffffff"
    elif case == "duplicate":
        tokens[2] = tokens[1]
    if case == "column":
        pq.write_table(pa.table({"scene_token": tokens}), src)
        bad_scene = None
    elif case.startswith("pickle"):
        src = tmp_path / "bad.pkl"
        entries = {t: {"poses": np.asarray(p)} for t, p in zip(tokens, poses)}
        if case == "pickle_shape":
            entries[bad_scene]["poses"] = entries[bad_scene]["poses"][:6]
        elif case == "pickle_sampling":
            entries[bad_scene]["trajectory_sampling"] = {"num_poses": 6, "time_horizon": 3.0, "interval_length": 0.5}
        predictions = [entries, entries] if case == "pickle_seeds" else [entries]
        bad_scene = None if case == "pickle_seeds" else bad_scene
        src.write_bytes(pickle.dumps({"team_name": "t", "predictions": predictions}))
    else:
        _write_raw(src, tokens, poses)
    out, export = tmp_path / "out", tmp_path / "submission.pkl"
    code = _evaluate(world_dataset.root, src, out, "--export-submission", str(export))
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert message in err and str(src) in err and f"field {field!r}" in err, err
    if bad_scene is not None:
        assert f"scene {bad_scene}" in err
    assert not out.exists() and not export.exists()


# -- the leaderboard pickle ----------------------------------------------------------------------
def _fake_navsim(monkeypatch):
    """navsim's Trajectory and nuPlan's TrajectorySampling, as dataclasses under their real module names."""

    @dataclass
    class TrajectorySampling:
        num_poses: int | None = None
        time_horizon: float | None = None
        interval_length: float | None = None

        def __hash__(self) -> int:  # as nuPlan's: a hashable (so allowed) dataclass default
            return hash((self.num_poses, self.time_horizon, self.interval_length))

    @dataclass
    class Trajectory:
        poses: np.ndarray
        trajectory_sampling: TrajectorySampling = TrajectorySampling(8, 4.0, 0.5)

    for module, cls in (("navsim.common.dataclasses", Trajectory),
                        ("nuplan.planning.simulation.trajectory.trajectory_sampling", TrajectorySampling)):
        parts = module.split(".")
        for depth in range(1, len(parts)):  # the parent packages, so that import finds the module
            if ".".join(parts[:depth]) not in sys.modules:
                monkeypatch.setitem(sys.modules, ".".join(parts[:depth]), types.ModuleType(".".join(parts[:depth])))
        fake = types.ModuleType(module)
        setattr(fake, cls.__name__, cls)
        cls.__module__, cls.__qualname__ = module, cls.__name__
        monkeypatch.setitem(sys.modules, module, fake)
    return Trajectory, TrajectorySampling


def test_export_round_trip_both_forms(world_dataset, expert, tmp_path, monkeypatch):
    submission, src = expert
    meta = ["--team-name", "CLEAR", "--authors", "A, B", "--email", "a@b.c", "--institution", "X", "--country", "Y"]
    navsim_pkl, plain_pkl = tmp_path / "navsim.pkl", tmp_path / "plain.pkl"
    assert _evaluate(world_dataset.root, src, tmp_path / "out", "--export-submission", str(navsim_pkl), *meta) == 0
    assert cli(["evaluate", "--dataset", str(world_dataset.root), "--submission", str(src), "--export-only",
                "--export-submission", str(plain_pkl), "--export-form", "plain"]) == 0
    raw = navsim_pkl.read_bytes()
    assert b"numpy._core" not in raw  # NAVSIM's NumPy 1.23 can load it
    for path in (navsim_pkl, plain_pkl):
        back, got_meta = read_navsim_pickle(path)
        order = np.argsort(submission.scene_token.astype(str))
        assert back.scene_token.tolist() == submission.scene_token[order].tolist()
        assert np.array_equal(back.poses, submission.poses[order])  # bit for bit
    assert got_meta == SubmissionMeta("", "", "", "", "")  # --export-only run without the team fields
    # the plain form loads with pickle alone, in NAVSIM's layout
    plain = pickle.loads(plain_pkl.read_bytes())
    assert list(plain) == ["team_name", "authors", "email", "institution", "country / region", "predictions"]
    assert len(plain["predictions"]) == 1 and set(plain["predictions"][0]) == set(submission.scene_token)
    first = next(iter(plain["predictions"][0].values()))
    assert first["poses"].shape == (8, 3) and first["trajectory_sampling"] == {"num_poses": 8, "time_horizon": 4.0,
                                                                                 "interval_length": 0.5}
    # the navsim form unpickles to navsim Trajectory objects where navsim is installed
    Trajectory, TrajectorySampling = _fake_navsim(monkeypatch)
    loaded = pickle.loads(raw)
    assert {k: loaded[k] for k in ("team_name", "authors", "email", "institution", "country / region")} == \
        {"team_name": "CLEAR", "authors": "A, B", "email": "a@b.c", "institution": "X", "country / region": "Y"}
    trajectory = loaded["predictions"][0][str(submission.scene_token[0])]
    assert isinstance(trajectory, Trajectory) and trajectory.trajectory_sampling == TrajectorySampling(8, 4.0, 0.5)
    assert np.array_equal(trajectory.poses, submission.poses[0])
    # evaluating the exported pickle gives the same CSV as the table it came from
    assert _evaluate(world_dataset.root, navsim_pkl, tmp_path / "from_pickle") == 0
    assert (tmp_path / "from_pickle" / "pdms.csv").read_bytes() == (tmp_path / "out" / "pdms.csv").read_bytes()


def test_reads_a_pickle_navsim_itself_wrote(world_dataset, expert, tmp_path, monkeypatch):
    """pickle.dump of real Trajectory objects (protocol 4, float32 poses, shared sampling) is read like NAVSIM reads it."""
    submission, _ = expert
    Trajectory, _ = _fake_navsim(monkeypatch)
    output = {str(t): Trajectory(p.astype(np.float32)) for t, p in zip(submission.scene_token, submission.poses)}
    path = tmp_path / "submission.pkl"
    path.write_bytes(pickle.dumps({"team_name": "t", "authors": "a", "email": "e", "institution": "i",
                                   "country / region": "c", "predictions": [output]}, protocol=4))
    for module in ("navsim.common.dataclasses", "nuplan.planning.simulation.trajectory.trajectory_sampling"):
        monkeypatch.delitem(sys.modules, module)  # our reader needs neither
    back, meta = read_navsim_pickle(path)
    assert meta.team_name == "t" and meta.country == "c"
    order = np.argsort(submission.scene_token.astype(str))
    got = dict(zip(back.scene_token, back.poses))
    for i in order:
        assert np.array_equal(got[submission.scene_token[i]], submission.poses[i].astype(np.float32).astype(np.float64))
    assert _evaluate(world_dataset.root, path, tmp_path / "out") == 0


def test_export_navsim_v2_is_what_the_v2_reader_reads(world_dataset, expert, tmp_path, monkeypatch):
    """``--format navsim-v2``: run_pdm_score_from_submission.py (v2) reads ``submission_data["first_stage_predictions"]``
    and ``["second_stage_predictions"]``, asserts one entry each and takes ``[0]``; a v1 file fails it with KeyError."""
    submission, src = expert
    v1, v2 = tmp_path / "v1.pkl", tmp_path / "v2.pkl"
    assert cli(["evaluate", "--dataset", str(world_dataset.root), "--submission", str(src), "--export-only",
                "--export-submission", str(v2), "--format", "navsim-v2", "--team-name", "CLEAR"]) == 0
    assert cli(["evaluate", "--dataset", str(world_dataset.root), "--submission", str(src), "--export-only",
                "--export-submission", str(v1)]) == 0
    Trajectory, TrajectorySampling = _fake_navsim(monkeypatch)
    data = pickle.loads(v2.read_bytes())
    assert list(data) == ["team_name", "authors", "email", "institution", "country / region", "first_stage_predictions",
                          "second_stage_predictions"]
    first, second = data["first_stage_predictions"], data["second_stage_predictions"]
    assert len(first) == 1 and len(second) == 1 and second[0] == {}  # no synthetic stage-two scenes in this dataset
    assert set(first[0]) == set(submission.scene_token.astype(str)) and data["team_name"] == "CLEAR"
    trajectory = first[0][str(submission.scene_token[0])]
    assert isinstance(trajectory, Trajectory) and trajectory.trajectory_sampling == TrajectorySampling(8, 4.0, 0.5)
    assert np.array_equal(trajectory.poses, submission.poses[0])
    with pytest.raises(KeyError, match="first_stage_predictions"):
        pickle.loads(v1.read_bytes())["first_stage_predictions"]
    back, _ = read_navsim_pickle(v2)  # and it reads back as a submission
    assert sorted(back.scene_token.tolist()) == sorted(submission.scene_token.tolist())
