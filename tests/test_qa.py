"""Driving QA: every generated answer agrees with the tables it came from (recomputed here from the
raw tables with shapely and a densely sampled path, not through clear_data.qa), every answer reads
back to its value, phrasings are data and ambiguous ones are refused, reruns give the same bytes,
and a hand-written ReCogDrive file lands whole: matched rows, unmatched ids and malformed lines
named with file:line, nothing lost."""

from __future__ import annotations

import json
import shutil
import tomllib
from collections import Counter, defaultdict

import numpy as np
import pytest
import shapely

from clear_data.errors import ConfigError
from clear_data.qa import QA_TYPES, load_templates, parse_answer, scene_prompts
from clear_data.qa.config import QaConfig
from clear_data.tables import Dataset
from pipelines.qa import DEFAULT_TEMPLATES, QaJobConfig, run

FRONT = 4.049  # NAVSIM's Pacifica: rear axle to front bumper


def _templates_dict() -> dict:
    return tomllib.loads(DEFAULT_TEMPLATES.read_text())


# -- an independent recomputation of the facts from the raw tables --------------------------------
def _local(points, pose):
    """Global (N, 2) → ego frame of ``pose`` (x, y, heading)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(points, float) - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _dense_path(future, length=120.0, step=0.02):
    pts = np.vstack([[0.0, 0.0], np.asarray(future)[:, :2]])
    run_ = np.hypot(*np.diff(pts, axis=0).T).sum()
    h = future[-1][2]
    pts = np.vstack([pts, pts[-1] + max(length - run_, 1.0) * np.array([np.cos(h), np.sin(h)])])
    dense, s = [pts[:1]], [np.zeros(1)]
    for a, b, s0 in zip(pts[:-1], pts[1:], np.concatenate([[0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])):
        n = max(int(np.hypot(*(b - a)) / step), 1)
        t = np.arange(1, n + 1) / n
        dense.append(a + t[:, None] * (b - a))
        s.append(s0 + t * np.hypot(*(b - a)))
    return np.vstack(dense), np.concatenate(s)


def _place(xy, dense, s):
    d = np.hypot(dense[:, 0] - xy[0], dense[:, 1] - xy[1])
    return s[np.argmin(d)], d.min()


def _reference(dataset: Dataset) -> dict[str, dict]:
    scenes = dataset.read("scenes").to_pylist()
    boxes = defaultdict(list)
    for a in dataset.read("agents", columns=["frame_token", "category", "box", "velocity"]).to_pylist():
        boxes[a["frame_token"]].append(a)
    lights = {(r["frame_token"], r["lane_connector_id"]): r["is_red"] for r in dataset.read("traffic_lights").to_pylist()}
    blocks, rbcs, lanes, areas = {}, {}, defaultdict(list), defaultdict(list)
    for r in dataset.read("map_roadblocks").to_pylist():
        blocks[(r["location"], str(r["roadblock_id"]))] = shapely.from_wkb(r["polygon"])
    for r in dataset.read("map_roadblock_connectors").to_pylist():
        rbcs[(r["location"], str(r["roadblock_connector_id"]))] = (shapely.from_wkb(r["polygon"]), r["intersection_id"])
    for r in dataset.read("map_lane_connectors").to_pylist():
        lanes[(r["location"], str(r["roadblock_connector_id"]))].append(
            (str(r["lane_connector_id"]), shapely.from_wkb(r["polygon"]), shapely.from_wkb(r["baseline_path"])))
    for r in dataset.read("map_areas").to_pylist():
        areas[(r["location"], r["layer"])].append(shapely.from_wkb(r["polygon"]))
    out = {}
    for sc in scenes:
        loc, pose, token = sc["map_location"], np.asarray(sc["ego_pose"]), sc["scene_token"]
        ego = shapely.Point(pose[0], pose[1])
        dense, s = _dense_path(sc["future_poses"])
        lead, vrus = [], []
        for a in boxes[token]:
            si, di = _place(a["box"][:2], dense, s)
            where = (a["category"], *a["box"][:2])
            if a["category"] == "vehicle" and di <= 2.0 and si > FRONT and si - a["box"][3] / 2 - FRONT <= 60.0:
                lead.append((max(si - a["box"][3] / 2 - FRONT, 0.0), np.hypot(*a["velocity"][:2]), where))
            if a["category"] in ("pedestrian", "bicycle") and di <= 5.0 and 0 < si - FRONT <= 40.0:
                vrus.append((si - FRONT, a["category"], di, where))
        route = [(rid, blocks[(loc, rid)], False) if (loc, rid) in blocks else (rid, rbcs[(loc, rid)][0], True)
                 for rid in sc["roadblock_ids"] if (loc, rid) in blocks or (loc, rid) in rbcs]
        inside = [i for i, r in enumerate(route) if r[1].contains(ego)]
        here = inside[0] if inside else int(np.argmin([r[1].distance(ego) for r in route]))
        junction = None
        for i in range(here, len(route)):
            rid, poly, is_conn = route[i]
            if is_conn and rbcs[(loc, rid)][1] is not None:
                cands = lanes[(loc, rid)]
                if i == here:
                    pick, dist = min(cands, key=lambda c: c[1].distance(ego)), 0.0
                else:
                    starts = _local([c[2].coords[0][:2] for c in cands], pose)
                    k = int(np.argmin([_place(p, dense, s)[1] for p in starts]))
                    pick, dist = cands[k], max(starts[k][0] - FRONT, 0.0)
                if dist <= 80.0:
                    state = lights.get((token, pick[0]))
                    junction = (i == here, dist, "none" if state is None else "red" if state else "green")
                break
        in_isect = any(p.contains(ego) for p in areas[(loc, "intersections")])
        road = ("junction" if (junction and junction[0]) or in_isect else
                "car_park" if any(p.contains(ego) for p in areas[(loc, "carpark_areas")]) else
                "approaching_junction" if junction else "road")
        out[token] = {"road": road, "junction": junction, "lead": min(lead) if lead else None, "vrus": sorted(vrus),
                      "maneuver": sc["maneuver"], "future": np.asarray(sc["future_poses"])}
    return out


def _influential(ref):
    cands = []
    j = ref["junction"]
    if j and j[2] == "red" and not j[0]:
        cands.append((j[1], 0, "traffic_light"))
    near = [v for v in ref["vrus"] if v[2] <= 3.0]
    if near:
        cands.append((near[0][0], 1 if near[0][1] == "pedestrian" else 2, near[0][1]))
    if ref["lead"]:
        cands.append((ref["lead"][0], 3, "vehicle"))
    cands = [c for c in cands if c[0] <= 40.0]
    return min(cands) if cands else None


def _listed(category, x, y) -> str:
    """How the prompt's object list writes a box: ``category (x, y, `` at 0.1 m."""
    one = lambda v: "0.0" if f"{v:.1f}" == "-0.0" else f"{v:.1f}"  # noqa: E731
    return f"{category} ({one(x)}, {one(y)}, "


def test_every_generated_answer_agrees_with_the_tables(qa_dataset):
    ref = _reference(qa_dataset)
    rows = qa_dataset.read("qa").to_pylist()
    assert {r["qa_type"] for r in rows} == set(QA_TYPES) and len(rows) == len(ref) * len(QA_TYPES)
    close = lambda a, b, tol=0.075: abs(a - b) <= tol  # noqa: E731  (shown at 0.1; the dense path is within 0.02)
    for r in rows:
        f, v, n = ref[r["scene_token"]], r["answer_value"], r["answer_numbers"]
        j, where = f["junction"], f"{r['scene_token']} {r['qa_type']}: {r['answer']!r}"
        signal = j[2] if j else "none"
        if r["qa_type"] == "scene":
            assert v == f"{f['road']}|{signal}", where
            assert (n == []) if f["road"] != "approaching_junction" else close(n[0], j[1]), where
        elif r["qa_type"] == "signal":
            assert v == signal and (n == [] if signal == "none" else close(n[0], j[1])), where
        elif r["qa_type"] == "lead_vehicle":
            assert v == ("yes" if f["lead"] else "no"), where
            assert not f["lead"] or _listed(*f["lead"][2]) in r["prompt"], f"{where}: the lead is not in the prompt"
            assert not f["lead"] or (close(n[0], f["lead"][0]) and close(n[1], f["lead"][1])), where
        elif r["qa_type"] == "vru":
            assert v == ("yes" if f["vrus"] else "no"), where
            assert not f["vrus"] or (n[0] == len(f["vrus"]) and close(n[1], f["vrus"][0][0])), where
            assert all(_listed(*u[3]) in r["prompt"] for u in f["vrus"]), f"{where}: a road user is not in the prompt"
        elif r["qa_type"] == "influential":
            expect = _influential(f)
            assert v == (expect[2] if expect else "none") and (not expect or close(n[0], expect[0])), where
        elif r["qa_type"] == "maneuver":
            assert v == f["maneuver"], where
        elif r["qa_type"] == "stop_go":
            assert v == ("stop" if f["maneuver"] == "stop" else "go"), where
        else:
            got = np.asarray(n).reshape(8, 3)
            assert np.abs(got - f["future"]).max() <= 0.051 and np.abs(got[:, 2] - f["future"][:, 2]).max() <= 0.0051, where
    counts = Counter((r["qa_type"], r["answer_value"]) for r in rows if r["qa_type"] != "plan")
    for qa_type, values in (("lead_vehicle", ("yes", "no")), ("signal", ("red", "green")), ("stop_go", ("stop", "go"))):
        assert all(counts[(qa_type, v)] for v in values), f"the fixture world no longer exercises {qa_type}: {counts}"


def test_answers_read_back_and_prompts_hold_no_answer(qa_dataset):
    templates = load_templates(_templates_dict())
    rows = qa_dataset.read("qa").to_pylist()
    for r in rows:
        parsed = parse_answer(templates, r["qa_type"], r["answer"])
        assert parsed is not None and (parsed.value, list(parsed.numbers)) == (r["answer_value"], r["answer_numbers"]), r
        assert r["question"] == templates.questions[r["qa_type"]][r["question_template"]]
    by_scene = defaultdict(set)
    for r in rows:
        by_scene[r["scene_token"]].add(r["prompt"])
    assert all(len(p) == 1 for p in by_scene.values()), "one prompt per scene"
    assert scene_prompts(qa_dataset) == {t: next(iter(p)) for t, p in by_scene.items()}
    agents = defaultdict(list)
    for a in qa_dataset.read("agents", columns=["frame_token", "category", "box"]).to_pylist():
        agents[a["frame_token"]].append((np.hypot(*a["box"][:2]), a["category"], a["box"][0], a["box"][1]))
    config = QaConfig()
    for token, (prompt,) in by_scene.items():  # the objects line lists the nearest boxes of the current frame
        near = sorted(a for a in agents[token] if a[0] <= config.objects_radius_m)[:config.max_objects]
        listed = prompt.split("Objects (category, x, y, speed m/s): ")[1].rstrip(".")
        assert listed == "none" if not near else [o.split(" (")[0] for o in listed.split("; ")] == [a[1] for a in near]
        if near:
            assert listed.split("; ")[0].split(" (")[1].startswith(f"{near[0][2]:.1f}, ".replace("-0.0,", "0.0,"))
    for r in rows:
        if r["qa_type"] == "plan":
            assert r["answer_value"] not in r["prompt"] and "command:" in r["prompt"]
        assert "lead" not in r["prompt"] and "junction" not in r["prompt"]
    used = Counter((r["qa_type"], r["question_template"]) for r in rows)
    assert all(sum(1 for t, _ in used if t == qa_type) >= 2 for qa_type in QA_TYPES), "several phrasings drawn per type"
    assert parse_answer(templates, "signal", "Purple, 3 m ahead.") is None


def test_templates_are_checked_when_loaded():
    base = _templates_dict()
    load_templates(base)
    cases = [
        (lambda d: d["lead_vehicle"]["answers"]["yes"].append("Yes, a vehicle {gap} m ahead."), "exactly once"),
        (lambda d: d["signal"]["answers"]["green"].append("Red, {distance} m ahead."), "ambiguous"),
        (lambda d: d["labels"]["signal"]["green"].append("my light is red"), "two values"),
        (lambda d: d.update(version=7), "version"),
        (lambda d: d.update(weather={}), "unknown sections"),
        (lambda d: d["vru"].pop("questions"), "[vru]"),
        (lambda d: d["stop_go"]["questions"].append("Stop at {distance}?"), "no placeholders"),
    ]
    for change, message in cases:
        data = tomllib.loads(DEFAULT_TEMPLATES.read_text())
        change(data)
        with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
            load_templates(data)


def test_reruns_and_seeds(qa_dataset, tmp_path):
    again = run(QaJobConfig(qa_dataset.root, progress=False))
    assert again.jobs.count("skipped") == len(again.jobs.results) and again.exit_code == 0
    fresh = tmp_path / "fresh"
    shutil.copytree(qa_dataset.root, fresh)
    shutil.rmtree(fresh / "qa")
    shutil.rmtree(fresh / "_markers" / "qa")
    run(QaJobConfig(fresh, progress=False))
    for path in sorted((qa_dataset.root / "qa").rglob("*.parquet")):
        assert path.read_bytes() == (fresh / path.relative_to(qa_dataset.root)).read_bytes(), path
    other = run(QaJobConfig(fresh, seed=3, progress=False))
    assert other.jobs.count("done") == len(other.jobs.results)
    a, b = qa_dataset.read("qa").to_pylist(), Dataset(fresh).read("qa").to_pylist()
    assert [(r["qa_id"], r["answer_value"]) for r in a] == [(r["qa_id"], r["answer_value"]) for r in b]
    assert any(x["question"] != y["question"] or x["answer"] != y["answer"] for x, y in zip(a, b))
    with pytest.raises(ConfigError, match="--seed"):
        QaJobConfig(fresh, seed=-1)


def _recogdrive_file(path, dataset: Dataset) -> dict[str, int]:
    """A hand-written ReCogDrive JSONL: matched by token, by image path and by string id, one unmatched
    id, four malformed lines, a blank line; a ``cam_type='cont'`` record (the four history frames' front
    images, oldest first) and a record with one null answer. Returns what each line should become."""
    scenes = dataset.read("scenes", columns=["scene_token", "log_name", "frame_tokens", "num_history_frames"]).to_pylist()
    t0, t1, t2 = (r["scene_token"] for r in scenes[:3])
    later = next(r for r in scenes if r["frame_tokens"][0] in {s["scene_token"] for s in scenes})  # its frame −3 is a scene
    cont = [f"/data/sensor_blobs/trainval/{later['log_name']}/CAM_F0/{f}.jpg"
            for f in later["frame_tokens"][:later["num_history_frames"]]]
    log1 = scenes[1]["log_name"]
    conv = lambda *turns: [{"from": f, "value": v} for f, v in turns]  # noqa: E731
    lines = [
        json.dumps({"id": 0, "token": t0, "image": ["x/CAM_F0/a.jpg"], "conversations": conv(
            ("system", "You are a vehicle trajectory prediction model."), ("human", "<image>\nWhere next?"),
            ("gpt", "Here is the planning trajectory [PT, (1.00, 0.00, 0.00)]."))}),
        json.dumps({"id": 1, "image": [f"/data/sensor_blobs/trainval/{log1}/CAM_F0/{t1}.jpg"], "conversations": conv(
            ("human", "Describe the scene."), ("gpt", "A road."), ("human", "Any light?"), ("gpt", "Green."))}),
        json.dumps({"id": t2, "conversations": conv(("human", "Stop or go?"), ("gpt", "Go."))}),
        json.dumps({"id": 17, "image": "nowhere/CAM_F0/zzz.jpg", "conversations": conv(("human", "Q"), ("gpt", "A"))}),
        '{"id": 5, "conversations": [',
        "",
        json.dumps({"id": 6, "conversations": conv(("gpt", "A"), ("human", "Q"))}),
        json.dumps({"id": 7, "image": []}),
        json.dumps({"id": 8, "conversations": conv(("human", "Q"), ("gpt", "A"), ("human", "dangling"))}),
        json.dumps({"id": 9, "image": cont, "conversations": conv(("human", "<image>" * 4 + "Plan?"), ("gpt", "Left."))}),
        json.dumps({"id": 10, "token": t0, "conversations": conv(("human", "Q1"), ("gpt", None), ("human", "Q2"),
                                                                    ("gpt", "A2"))}),
    ]
    path.write_text("\n".join(lines) + "\n")
    return {"rows": 6, "unmatched": 1, "malformed": 4, "dropped": 1, "lines": 10, "cont": later["scene_token"]}


def test_recogdrive_import_lands_whole(qa_dataset, tmp_path):
    from pipelines.cli import main

    root = tmp_path / "imp"
    shutil.copytree(qa_dataset.root, root)
    dataset = Dataset(root)
    path = tmp_path / "recogdrive_qa.jsonl"
    expected = _recogdrive_file(path, dataset)
    assert main(["qa", "--dataset", str(root), "--import", str(path), "--list-unmatched"]) == 1  # malformed → 1
    rows = [r for r in dataset.read("qa").to_pylist() if r["source"] == "recogdrive"]
    assert len(rows) == expected["rows"]
    assert next(r for r in rows if r["import_line"] == 10)["scene_token"] == expected["cont"]  # the last image's frame
    assert [(r["question"], r["answer"]) for r in rows if r["import_line"] == 11] == [("Q2", "A2")]  # the null turn alone
    first = next(r for r in rows if r["import_line"] == 1)
    assert first["question"] == "<image>\nWhere next?" and first["system"].startswith("You are") and first["qa_type"] == "imported"
    assert first["prompt"] == next(r["prompt"] for r in dataset.read("qa").to_pylist()
                                   if r["scene_token"] == first["scene_token"] and r["source"] == "generated")
    assert sorted((r["import_line"], r["turn"]) for r in rows) == [(1, 0), (2, 0), (2, 1), (3, 0), (10, 0), (11, 0)]
    failures = dataset.read("failures").to_pylist()
    failures = [f for f in failures if f["stage"] == "qa_import"]
    named = sorted(int(f["error"].split(":")[1]) for f in failures)
    assert named == [4, 5, 7, 8, 9, 11] and all(f["error"].startswith(f"{path.name}:") for f in failures)
    kinds = Counter(f["error_type"] for f in failures)
    assert kinds == {"UnmatchedRecord": expected["unmatched"], "MalformedRecord": expected["malformed"] + expected["dropped"]}
    assert "record id '17'" in next(f["error"] for f in failures if f["error_type"] == "UnmatchedRecord")
    assert "conversations[1]" in next(f["error"] for f in failures if f["error"].startswith(f"{path.name}:11:"))
    # every non-blank line is accounted for: rows of its record, or one failures row (line 11: both)
    assert len({r["import_line"] for r in rows}) + len(failures) - expected["dropped"] == expected["lines"]
    summary = run(QaJobConfig(root, imports=(path,), progress=False))  # without --list-unmatched: a new setting
    assert summary.imports.count("done") == 1
    assert "1 records of scenes not in the dataset, 4 malformed, 1 turns dropped" in summary.render()
    assert not [f for f in dataset.read("failures").to_pylist() if f["error_type"] == "UnmatchedRecord"]
    summary = run(QaJobConfig(root, imports=(path,), progress=False))
    assert summary.imports.count("skipped") == 1
    path.write_text(path.read_text().replace('"Go."', '"Go on."'))
    summary = run(QaJobConfig(root, imports=(path,), progress=False))
    assert summary.imports.count("done") == 1
    assert "Go on." in [r["answer"] for r in dataset.read("qa").to_pylist() if r["source"] == "recogdrive"]
    assert len([r for r in dataset.read("qa").to_pylist() if r["source"] == "recogdrive"]) == expected["rows"]


def test_recogdrive_subset_import_counts_unmatched_and_exits_0(qa_dataset, tmp_path):
    """Importing a file of the whole split into a smaller dataset: the records of other scenes are counted, exit 0."""
    from pipelines.cli import main

    root = tmp_path / "sub"
    shutil.copytree(qa_dataset.root, root)
    token = Dataset(root).read("scenes", columns=["scene_token"]).column("scene_token")[0].as_py()
    conv = [{"from": "human", "value": "Q"}, {"from": "gpt", "value": "A"}]
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    a.write_text("".join(json.dumps({"id": i, "token": t, "conversations": conv}) + "\n"
                         for i, t in enumerate([token] + [f"navtrain-{i}" for i in range(50)])))
    b.write_text(json.dumps({"id": 0, "token": token, "conversations": conv}) + "\n")
    assert main(["qa", "--dataset", str(root), "--import", str(a), str(b)]) == 0  # one flag, two files
    summary = run(QaJobConfig(root, imports=(a, b), progress=False))
    assert "a.jsonl: 51 records → 1 rows for 1 scenes; 50 records of scenes not in the dataset" in summary.render()
    assert summary.exit_code == 0


def test_recogdrive_json_array_names_lines(tmp_path):
    from clear_data.qa import read_recogdrive

    good = {"id": 0, "token": "t", "conversations": [{"from": "human", "value": "Q"}, {"from": "gpt", "value": "A"}]}
    path = tmp_path / "qa.json"
    path.write_text("[\n" + json.dumps(good) + ",\n" + json.dumps(good) + ",\n  {\"id\": 2, oops}\n]\n")
    records, bad = read_recogdrive(path)
    assert [r.line for r in records] == [2, 3] and len(bad) == 1 and str(bad[0]).startswith("qa.json:4: not valid JSON")
    (tmp_path / "ok.json").write_text(json.dumps([good, good], indent=1))
    records, bad = read_recogdrive(tmp_path / "ok.json")
    assert len(records) == 2 and not bad and records[1].line > records[0].line
