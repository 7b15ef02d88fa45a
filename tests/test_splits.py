"""The split by log (clear_data.splits, `clear-data split`) and the by-log bootstrap of the report."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from clear_data.errors import ConfigError
from clear_data.evaluation.bootstrap import interval, log_draws, replicates
from clear_data.splits import ROLES, RoleRules, assign_roles, read_splits
from clear_data.splits.roles import FRACTION, LIST, role_counts
from pipelines.cli import main as cli

LOGS = [f"2021.0{m}.0{d}.10.00.00_veh-{v:02d}_0000{d}_0100{d}" for m in range(1, 4) for d in range(1, 5) for v in (3, 7)]
FRACTIONS = {"generative": 0.4, "cognitive": 0.2, "contrastive": 0.2, "validation": 0.1, "test": 0.1}


def _flat(assignment) -> dict[str, str]:
    return {log: role for role, entries in assignment.items() for log, _ in entries}


def test_the_split_is_by_log_deterministic_disjoint_and_complete():
    rules = RoleRules(FRACTIONS, seed=3)
    a = assign_roles(LOGS, rules)
    assert a == assign_roles(list(reversed(LOGS)), rules)  # independent of the order logs come in
    owner = _flat(a)
    assert sorted(owner) == sorted(LOGS) and sum(len(v) for v in a.values()) == len(LOGS)  # each log one role
    assert {r: len(v) for r, v in a.items()} == role_counts(len(LOGS), FRACTIONS) == {
        "generative": 10, "cognitive": 5, "contrastive": 5, "validation": 2, "test": 2}
    other = assign_roles(LOGS, RoleRules(FRACTIONS, seed=4))
    assert _flat(other) != owner  # the seed draws another assignment
    # a new log changes the roles of few others: the draw is per log, not by position
    grown = _flat(assign_roles(LOGS + ["2021.09.09.10.00.00_veh-99_00001_01001"], rules))
    assert sum(grown[log] != owner[log] for log in LOGS) <= 4


def test_too_few_logs_are_refused_with_how_many_are_needed():
    with pytest.raises(ConfigError, match=r"needs at least 5 logs .*it has 4"):
        assign_roles(LOGS[:4], RoleRules(FRACTIONS))
    assert role_counts(5, FRACTIONS) == dict.fromkeys(ROLES, 1)  # five logs: one a role


def test_explicit_roles_and_shared_logs_only_when_allowed():
    test = LOGS[:3]
    a = assign_roles(LOGS, RoleRules(FRACTIONS, explicit={"test": tuple(test)}))
    assert [log for log, _ in a["test"]] == test and {how for _, how in a["test"]} == {LIST}
    assert {how for r in ROLES if r != "test" for _, how in a[r]} == {FRACTION}
    assert not set(test) & {log for r in ROLES if r != "test" for log, _ in a[r]}
    shared = {"generative": (LOGS[0],), "validation": (LOGS[0],), "test": (LOGS[1],)}
    with pytest.raises(ConfigError, match="allow_shared"):
        assign_roles(LOGS, RoleRules(FRACTIONS, explicit=shared))
    assert assign_roles(LOGS, RoleRules(FRACTIONS, explicit=shared, allow_shared=True))["validation"] == [(LOGS[0], LIST)]
    with pytest.raises(ConfigError, match="not in the dataset"):
        assign_roles(LOGS, RoleRules(FRACTIONS, explicit={"test": ("no-such-log",)}))
    with pytest.raises(ConfigError, match="unknown role"):
        RoleRules({"train": 1.0})


def test_split_command_writes_the_table_from_fractions_lists_and_sql(world_dataset, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(world_dataset.root, root)
    from clear_data.tables import Dataset

    dataset = Dataset(root)
    logs = sorted(set(dataset.read("scenes", columns=["log_name"]).column("log_name").to_pylist()))
    assert cli(["split", "--dataset", str(root)]) == 2  # 3 logs cannot fill 5 roles
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs at least 5 logs" in err[0]
    config = tmp_path / "split.toml"
    config.write_text("[fractions]\ncognitive = 0\nvalidation = 0\n"
                      f"[sql]\ntest = \"log_name = '{logs[2]}'\"\n")
    assert cli(["split", "--dataset", str(root), "--config", str(config)]) == 0
    splits = read_splits(dataset)
    assert splits.roles["test"] == (logs[2],) and splits.roles["cognitive"] == () and not splits.shared
    assert sorted(splits.logs("generative", "contrastive")) == logs[:2]
    table = dataset.read("splits").to_pylist()
    assert [r["log_name"] for r in table] == logs and {r["assigned_by"] for r in table if r["role"] == "test"} == {"sql"}
    capsys.readouterr()
    assert cli(["split", "--dataset", str(root), "--config", str(config)]) == 0
    assert "unchanged" in capsys.readouterr().out and read_splits(dataset).fingerprint == splits.fingerprint
    # a job refuses a role the split left empty, naming it
    assert cli(["train", "llm", "--dataset", str(root), "--preset", "tiny"]) == 2
    assert "cognitive" in capsys.readouterr().err


def test_every_training_run_records_its_logs_disjoint_from_test_and_its_upstream_hashes(model_dataset):
    from clear_models.train.checkpoint import weights_sha256

    splits = read_splits(model_dataset)
    models = model_dataset.root / "models"
    runs = {m: json.loads((models / m / "default" / "run.json").read_text()) for m in ("vae", "decoder")}
    for model, record in runs.items():
        data = record["data"]
        assert data["splits"] == splits.fingerprint and data["role"] == "generative"
        assert data["logs"] == splits.logs("generative") and data["validation_logs"] == splits.logs("validation")
        assert not set(data["logs"]) & set(splits.logs("test")), model
    assert runs["decoder"]["upstream"] == {"vae": weights_sha256(models / "vae" / "default")}


def test_bootstrap_resamples_logs_not_scenes_on_a_hand_made_case():
    # two logs: A has three scenes of 1.0, B one of 0.0 (and a NaN scene that counts nowhere)
    logs = np.array(["A", "A", "A", "B", "B"])
    values = np.array([1.0, 1.0, 1.0, 0.0, np.nan])
    codes, draws = log_draws(logs, 4, seed=0)
    draws = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])  # every draw of two logs, by hand
    assert replicates(values, codes, draws).tolist() == [1.0, 0.75, 0.75, 0.0]  # scene-weighted means
    assert interval(np.array([0.0, 0.75, 0.75, 1.0]), 0.5) == (0.5625, 0.8125)
    codes, draws = log_draws(logs, 2000, seed=1)
    lo, hi = interval(replicates(values, codes, draws))
    assert lo == 0.0 and hi == 1.0  # with two logs the interval spans both — scene resampling would claim ±0.4
    same = replicates(values, codes, draws) - replicates(values, codes, draws)
    assert interval(same) == (0.0, 0.0)  # paired replicates: a row minus itself has no spread
