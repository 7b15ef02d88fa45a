"""Scheduler and scorer objectives on hand-made numbers; the scheduler, scorer and planner end to end on the
test world (decoder pools → train scheduler and scorer → plan → submission, plan and latency tables)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from clear_data.errors import ConfigError
from clear_data.tables import load_schema
from clear_models.scheduler.config import SchedulerConfig
from clear_models.scheduler.model import scheduler_loss
from clear_models.scorer.config import ScorerConfig
from clear_models.scorer.model import SUBSCORES, listwise_loss, pdms_formula, rank_loss, score_of, scorer_loss
from pipelines.cli import main as cli


def test_hinge_counts_only_pairs_beyond_the_margin():
    pdms = torch.tensor([[0.9, 0.5, 0.52, 0.9]])
    scores = torch.tensor([[0.0, 0.2, -0.1, 0.5]])
    # pairs with y_i − y_j > 0.05: (0,1), (0,2), (3,1), (3,2); (1,2), (2,1) are within the margin, (0,3) tie
    hinges = [max(0, 0.05 - (scores[0, i] - scores[0, j]).item()) for i, j in ((0, 1), (0, 2), (3, 1), (3, 2))]
    assert torch.isclose(rank_loss(scores, pdms, 0.05), torch.tensor(sum(hinges) / 4))
    assert rank_loss(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.9, 0.1]]), 0.05) == 0  # ordered beyond the margin
    assert rank_loss(scores, torch.full((1, 4), 0.7), 0.05) == 0  # no pair: 0, not NaN
    loss, terms = scorer_loss(scores[..., None], pdms, None, ScorerConfig(rank_weight=2.0, mse_weight=0.5))
    assert torch.isclose(loss, 2.0 * torch.tensor(terms["rank"]) + 0.5 * (scores - pdms).square().mean())


def test_listwise_loss_on_hand_made_numbers():
    pdms, scores = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 0.0]])
    # τ = 1: target softmax(1, 0) = (e, 1) / (e + 1); the scores' softmax is (1/2, 1/2) → cross-entropy log 2
    assert torch.isclose(listwise_loss(scores, pdms, 1.0), torch.log(torch.tensor(2.0)))
    p = torch.softmax(pdms, -1)
    assert torch.isclose(listwise_loss(pdms.clone(), pdms, 1.0), -(p * torch.log(p)).sum())  # minimum: the entropy
    worse = listwise_loss(torch.tensor([[0.0, 1.0]]), pdms, 1.0)
    assert worse > listwise_loss(scores, pdms, 1.0)  # ranking the worse candidate first costs more
    same = listwise_loss(torch.tensor([[0.3, 0.1]]), torch.tensor([[0.9, 0.7]]), 0.05)
    assert torch.isclose(same, listwise_loss(torch.tensor([[0.5, 0.3]]), torch.tensor([[0.6, 0.4]]), 0.05))  # shifts


def test_sub_score_heads_combine_by_the_metric_formula(pipeline_dataset):
    rows = pipeline_dataset.read("candidates", columns=["pdms", *SUBSCORES]).to_pandas()
    labels = torch.tensor(rows[list(SUBSCORES)].to_numpy())
    assert torch.equal(pdms_formula(labels), torch.tensor(rows["pdms"].to_numpy()))  # exactly the stored pdms
    config = ScorerConfig(target="subscores", ranking="listwise")
    logits = torch.full((1, 2, 5), 30.0)  # every head certain of a pass
    logits[0, 1, 1] = -30.0  # ... but candidate 1 leaves the drivable area
    assert torch.allclose(score_of(logits, config), torch.tensor([[1.0, 0.0]]), atol=1e-6)
    loss, terms = scorer_loss(logits, torch.tensor([[1.0, 0.0]]), torch.tensor([[[1.0] * 5, [1, 0, 1, 1, 1.0]]]), config)
    assert terms["fit"] < 1e-6 and torch.isfinite(loss)
    with pytest.raises(ConfigError):
        ScorerConfig(target="nc")


def test_scheduler_targets_hard_soft_and_values():
    logits = torch.tensor([[2.0, 0.0, -1.0]])
    values = torch.tensor([[0.80, 0.82, 0.10]])
    k_opt = torch.tensor([1])
    hard, _ = scheduler_loss(logits, torch.zeros(1, 3), k_opt, values, SchedulerConfig())
    assert torch.isclose(hard, torch.nn.functional.cross_entropy(logits, k_opt))
    soft, _ = scheduler_loss(logits, torch.zeros(1, 3), k_opt, values, SchedulerConfig(target="soft", temperature=0.02))
    target = torch.softmax(values / 0.02, dim=-1)
    assert torch.isclose(soft, -(target * torch.log_softmax(logits, -1)).sum())
    assert target[0, 0] > 0.2 and target[0, 2] < 1e-6  # a near-tie shares the mass; a bad scheme gets none
    both, terms = scheduler_loss(logits, values, k_opt, values, SchedulerConfig(value_weight=1.0))
    assert terms["value_mse"] == 0 and torch.isclose(both, hard)
    with pytest.raises(ConfigError, match="the value head must be trained"):
        SchedulerConfig(decision="values")  # the value head must be trained to decide by it


@pytest.fixture(scope="module")
def planned(model_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("planner") / "ds"
    shutil.copytree(model_dataset.root, root)
    grid = root / "grid.toml"
    grid.write_text("[grid]\nalphas = [0.0, 0.5, 1.0]\nsizes = [4, 8]\n")
    assert cli(["pools", "--dataset", str(root), "--generator", "clear-decoder", "--config", str(grid)]) == 0
    visual = root / "visual.toml"
    visual.write_text('[data]\nmemory = "visual"\nn = 8\n')
    tiny = ["--dataset", str(root), "--preset", "tiny", "--epochs", "2", "--config", str(visual)]
    assert cli(["train", "scheduler", *tiny, "--batch-size", "8"]) == 0
    assert cli(["train", "scorer", *tiny, "--batch-size", "8"]) == 0
    assert cli(["train", "scorer", *tiny, "--batch-size", "8", "--name", "visual"]) == 0
    out = root / "plans"
    assert cli(["plan", "--dataset", str(root), "--out", str(out / "adaptive.parquet")]) == 0
    assert cli(["plan", "--dataset", str(root), "--out", str(out / "fixed.parquet"), "--alpha", "0.5", "--n", "8",
                "--role", "contrastive"]) == 0
    return root


def test_planner_writes_a_submission_per_test_scene_with_plan_latency_and_provenance(planned):
    from clear_data.splits import read_splits, role_tokens
    from clear_data.tables import Dataset
    from clear_models.train.checkpoint import weights_sha256

    dataset = Dataset(planned)
    roles = read_splits(dataset)
    test = role_tokens(dataset, roles, "test")
    scenes = len(test)
    assert 0 < scenes < dataset.read("scenes", columns=["scene_token"]).num_rows
    sub = pq.read_table(planned / "plans" / "adaptive.parquet")
    assert sorted(sub.column("scene_token").to_pylist()) == test
    load_schema("submission").conform(sub, "adaptive")
    assert sub.num_rows == scenes and len(set(sub.column("scene_token").to_pylist())) == scenes
    poses = np.asarray(sub.column("poses").to_pylist(), dtype=float)
    assert poses.shape == (scenes, 8, 3) and np.isfinite(poses).all()
    plan = pq.read_table(planned / "plans" / "adaptive.plan.parquet").to_pandas()
    assert set(plan["n"]) <= {4, 8} and (plan["scheme_id"] >= 0).all() and (plan["chosen"] < plan["n"]).all()
    latency = pq.read_table(planned / "plans" / "adaptive.latency.parquet").to_pandas().set_index("stage")
    assert {"read_inputs", "scheduler", "decoder", "scorer", "total"} <= set(latency.index)
    assert (latency["seconds"] >= 0).all() and latency.loc["total", "seconds"] >= latency.loc["decoder", "seconds"]
    fixed = pq.read_table(planned / "plans" / "fixed.plan.parquet").to_pandas()
    assert sorted(fixed["scene_token"]) == role_tokens(dataset, roles, "contrastive")
    assert set(fixed["n"]) == {8} and set(fixed["alpha"]) == {0.5} and (fixed["scheme_id"] == -1).all()
    record = json.loads((planned / "plans" / "adaptive.run.json").read_text())
    models = planned / "models"
    assert record["logs"] == roles.logs("test") and record["splits"] == roles.fingerprint and record["in_sample_logs"] == []
    assert record["upstream"] == {m: weights_sha256(models / m / "default") for m in ("decoder", "scheduler", "scorer", "vae")}
    # the contrastive logs trained the scorer and the scheduler: a plan of them says so
    assert json.loads((planned / "plans" / "fixed.run.json").read_text())["in_sample_logs"] == roles.logs("contrastive")


def test_planner_is_deterministic(planned, tmp_path):
    again = tmp_path / "again.parquet"
    assert cli(["plan", "--dataset", str(planned), "--out", str(again)]) == 0
    a = pq.read_table(planned / "plans" / "adaptive.parquet")
    assert a.equals(pq.read_table(again))
    assert (planned / "models" / "scheduler" / "default" / "k_opt_confusion.png").is_file()


@pytest.mark.parametrize("model, batch", [("scheduler", "8"), ("scorer", "8")])
def test_a_stopped_and_resumed_run_ends_with_the_fixture_runs_weights(planned, tmp_path, model, batch):
    """The fixture's settings, stopped mid-epoch 2 and resumed: the weights of the uninterrupted run, byte for byte."""
    root = tmp_path / "ds"
    shutil.copytree(planned, root)
    runs = root / "models" / model
    steps = json.loads((runs / "default" / "metrics.json").read_text())["steps"]
    argv = ["train", model, "--dataset", str(root), "--preset", "tiny", "--epochs", "2", "--config", str(root / "visual.toml"),
            "--batch-size", batch, "--name", "cut"]
    assert cli(argv + ["--max-steps", str(steps // 2 + 1)]) == 0
    assert not (runs / "cut" / "model.safetensors").exists()
    assert cli(argv) == 0
    assert (runs / "cut" / "model.safetensors").read_bytes() == (runs / "default" / "model.safetensors").read_bytes()


def test_report_measures_every_row_on_the_test_logs_with_intervals_and_rerun_bytes(planned):
    from clear_data.splits import read_splits, role_tokens
    from clear_data.tables import Dataset

    assert cli(["report", "--dataset", str(planned)]) == 0
    report = planned / "report"
    text = (report / "report.md").read_text()
    for row in ("(a) visual scorer", "(b) LLM scorer", "(c) LLM scorer + adaptive", "expert", "PDM-Closed",
                "constant velocity", "oracle of (a), (b)'s pools", "oracle of (c)'s pools", "oracle best-of-pool"):
        assert row in text, row
    dataset = Dataset(planned)
    roles = read_splits(dataset)
    record = json.loads((report / "report.json").read_text())
    assert record["test_logs"] == roles.logs("test") and record["scenes"] == len(role_tokens(dataset, roles, "test"))
    assert record["fixed_scheme"] == {"alpha": 0.5, "n": 8, "paper": False}  # the test grid has no N = 64
    rows = {r["name"]: r for r in record["rows"]}
    for r in rows.values():
        lo, hi = r["ci95"]
        assert r["scenes"] == record["scenes"] and lo <= 100 * r["averages"]["pdms"]["score"] + 1e-9 and lo <= hi, r
    # a CLEAR row is bounded by the oracle of the pools it chose from
    fixed_oracle = rows["oracle of (a), (b)'s pools (α=0.5 N=8)"]["averages"]["pdms"]["score"]
    for name in ("(a) visual scorer, fixed α=0.5 N=8", "(b) LLM scorer, fixed α=0.5 N=8"):
        assert rows[name]["averages"]["pdms"]["score"] <= fixed_oracle + 1e-9
    adaptive = rows["(c) LLM scorer + adaptive scheduler"]["averages"]["pdms"]["score"]
    assert adaptive <= rows["oracle of (c)'s pools (the schemes it chose)"]["averages"]["pdms"]["score"] + 1e-9
    assert set(record["differences"]["pdms"]) == {"(b) − (a)", "(c) − (b)"}
    # a row is the evaluate command's score of that row's submission
    assert cli(["evaluate", "--dataset", str(planned), "--submission", str(report / "submissions" / "plan_c.parquet"),
                "--out", str(planned / "check")]) == 0
    summary = json.loads((planned / "check" / "pdms_summary.json").read_text())
    assert abs(summary["score"] - adaptive) < 1e-12
    assert (report / "ablation.png").stat().st_size > 5_000 and (report / "latency.md").is_file()
    first = {name: (report / name).read_bytes() for name in ("report.md", "report.json")}
    assert cli(["report", "--dataset", str(planned)]) == 0
    assert {name: (report / name).read_bytes() for name in first} == first  # the same report, byte for byte


def test_plan_refuses_a_scorer_trained_on_another_decoder(planned, tmp_path, capsys):
    root = tmp_path / "ds"
    shutil.copytree(planned, root, ignore=shutil.ignore_patterns("report", "plans", "check"))
    tiny = ["--dataset", str(root), "--preset", "tiny", "--epochs", "1", "--batch-size", "8", "--seed", "5"]
    assert cli(["train", "decoder", *tiny, "--name", "other"]) == 0
    capsys.readouterr()
    args = ["plan", "--dataset", str(root), "--out", str(tmp_path / "p.parquet"), "--alpha", "0.5", "--n", "8"]
    assert cli([*args, "--decoder", "other"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trained with decoder" in err[0] and "models/decoder/other" in err[0]
    assert err[0].count("models/scorer/default") == 1
    assert cli(args) == 0  # the decoder it was trained with




def test_both_memory_keeps_vision_beside_h_llm_tagged_by_source():
    from clear_models.data.memory import SceneMemory, both_memory, source_parts

    visual = SceneMemory(["s"], np.ones((1, 3, 4), np.float16), np.ones((1, 3), bool), "visual:bev")
    llm = SceneMemory(["s"], np.full((1, 2, 6), 2, np.float16), np.array([[True, False]]), "llm:abc")
    both = both_memory(visual, llm)
    assert both.states.shape == (1, 5, 8) and both.mask.tolist() == [[True, True, True, True, False]]
    assert both.states[0, :3, :4].tolist() == [[1] * 4] * 3 and both.states[0, :3, 4:6].max() == 0  # padded
    assert both.states[0, :, 6].tolist() == [1, 1, 1, 0, 0] and both.states[0, :, 7].tolist() == [0, 0, 0, 1, 1]
    assert source_parts(both.source) == ("both", "bev", "llm:abc")
