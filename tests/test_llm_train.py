"""Fine-tuning the cognition LLM and its hidden-state table, on the test world with a tiny Qwen 3.5:
the prompt view, length-bucketed batches that resume at the exact batch, the task's answer-only
loss (equal to transformers' own), the loss falling, a shared prompt giving the same loss and gradients, batched greedy decoding equal to one prompt at
a time, the `train llm` job end to end (held-out figures, export loadable by load_base, resume
bit-identical), and `llm-features`: a schema-valid row for every scene, (L, K, D) as asked,
byte-identical on rerun, redone for a new checkpoint, streamed by the loader."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from clear_data.errors import ConfigError, SchemaError
from clear_data.qa.prompt import HEADER, PromptView, view_prompt
from clear_data.splits import read_splits
from clear_data.tables import Dataset, load_schema
from clear_data.tables.files import current_umask
from clear_models.llm.config import LlmConfig
from clear_models.llm.corpus import QaItem, balance_repeats, load_qa_corpus
from clear_models.llm.evaluate import greedy_answers, score
from clear_models.llm.model import build_model, load_base, model_hash, save_model
from clear_models.llm.sequences import IGNORE_INDEX, collate, encode_example, encode_examples
from clear_models.llm.task import LlmTask, QaBatches, prompt_units, tokenizer_texts
from clear_models.llm.tokenizer import train_tokenizer
from clear_models.train.distributed import Processes
from pipelines.cli import main as cli
from pipelines.qa import read_templates

DEFAULTS = Path(__file__).resolve().parents[1] / "pipelines" / "configs" / "train_llm.toml"

QUICK = """
[data]
max_train_scenes = 6
[eval]
per_type = 2
batch_size = 16
[train]
warmup_steps = 2
log_every = 2
checkpoint_every = 4
"""


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def corpus(qa_dataset):
    roles = read_splits(qa_dataset)
    return load_qa_corpus(qa_dataset, PromptView(header=False, objects_behind=False), roles.logs("cognitive"),
                          roles.logs("validation"), max_train_scenes=6)


@pytest.fixture(scope="module")
def tokenizer(corpus):
    return train_tokenizer(tokenizer_texts(list(corpus.train), False), 2048)


def _config() -> LlmConfig:
    return LlmConfig(view=PromptView(header=False, objects_behind=False), max_train_scenes=6, eval_per_type=2)


def test_prompt_view_keeps_what_the_questions_ask(corpus, qa_dataset):
    prompts = {r["scene_token"]: r["prompt"] for r in qa_dataset.read("qa", columns=["scene_token", "prompt"]).to_pylist()}
    full = next(p for p in prompts.values() if "; " in p.split("\n")[-1])
    assert view_prompt(full, PromptView()) == full
    short = view_prompt(full, PromptView(header=False, objects_behind=False, max_objects=2))
    lines = short.split("\n")
    assert HEADER not in short and lines[:-1] == full.split("\n")[1:-1]
    kept = lines[-1].split(": ", 1)[1].rstrip(".").split("; ")
    assert len(kept) <= 2 and all(float(o.split("(")[1].split(",")[0]) >= 0 for o in kept if o != "none")
    assert all(o in full for o in kept if o != "none")
    with pytest.raises(SchemaError):
        view_prompt("not a scene prompt", PromptView(header=False))
    assert corpus.train_scenes == 6 and {it.scene_token for it in corpus.train}.isdisjoint(it.scene_token for it in corpus.heldout)
    assert len(corpus.heldout) == 8 * corpus.heldout_scenes  # the scenes max_train_scenes leaves out go nowhere
    assert corpus.heldout and all(HEADER not in it.prompt for it in corpus.train)


def test_batches_bucket_by_length_and_resume_at_the_exact_batch(corpus, tokenizer):
    examples = encode_examples(tokenizer, [it.prompt for it in corpus.train], [it.question for it in corpus.train],
                               [it.answer for it in corpus.train], 512, None)
    one = corpus.train[5]
    assert examples[5] == encode_example(tokenizer, one.prompt, one.question, one.answer, 512, None)
    whole = QaBatches(examples, 4, seed=1, pad_id=0)
    whole.set_epoch(1)
    expected = [b["input_ids"].tolist() for b in whole]
    assert len(expected) == len(whole) == 12 and sorted(i for b in whole.plan() for i in b) == list(range(48))
    lengths = np.array([len(e) for e in examples])

    def padding(batches) -> int:
        return int(sum(len(b) * lengths[b].max() - lengths[b].sum() for b in batches))

    exact = np.argsort(lengths, kind="stable")
    bound = padding([exact[i:i + 4] for i in range(0, 48, 4)]) + 2 * 7 * 48  # each position within its bucket of 8
    shuffled = np.random.default_rng(0).permutation(48)
    assert padding(whole.plan()) <= bound and padding(whole.plan()) < padding([shuffled[i:i + 4] for i in range(0, 48, 4)]) / 2
    whole.set_epoch(2)
    assert [b.tolist() for b in whole.plan()] != [b.tolist() for b in QaBatches(examples, 4, 1, 0).plan()]
    part = QaBatches(examples, 4, seed=1, pad_id=0)
    part.set_epoch(1)
    seen = []
    for batch in part:
        seen.append(batch["input_ids"].tolist())
        part.record(batch)
        if len(seen) == 5:
            break
    resumed = QaBatches(examples, 4, seed=1, pad_id=0)
    resumed.load_state_dict(part.state_dict())
    resumed.set_epoch(1)
    assert seen + [b["input_ids"].tolist() for b in resumed] == expected
    ranks = [QaBatches(examples, 4, 1, 0, rank=r, world_size=2) for r in (0, 1)]
    shares = [sorted(i for b in r.plan() for i in b) for r in ranks]
    assert len(ranks[0]) == len(ranks[1]) == 6 and not set(shares[0]) & set(shares[1])


def test_task_loss_is_on_answer_tokens_only_and_falls(corpus, tokenizer):
    model = build_model("tiny", tokenizer, seed=0)
    task = LlmTask(model, tokenizer, corpus, read_templates(None), _config(), 0, {"preset": "tiny"})
    batches = task.batches(Processes(), 4)
    batch = next(iter(batches))
    loss, _ = task.loss(model, batch)
    with torch.no_grad():
        reference = model(**batch).loss  # transformers' shifted labels, -100 ignored
        logits = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits[:, :-1]
    labels = batch["labels"][:, 1:]
    answer = labels != IGNORE_INDEX
    manual = torch.nn.functional.cross_entropy(logits[answer], labels[answer])
    assert torch.allclose(loss, reference, atol=1e-5) and torch.allclose(loss, manual, atol=1e-5)
    assert 0 < int(answer.sum()) < int(batch["attention_mask"].sum()) // 3  # the prompt is most of the tokens
    changed = {k: v.clone() for k, v in batch.items()}
    prompt = (batch["labels"] == IGNORE_INDEX) & (batch["attention_mask"] == 1)
    changed["labels"][prompt] = 5  # labels on prompt tokens would change the loss …
    assert not torch.allclose(task.loss(model, changed)[0], loss)
    changed = {k: v.clone() for k, v in batch.items()}
    changed["input_ids"][0, -1] = 7  # … a pad token's id does not
    if batch["attention_mask"][0, -1] == 0:
        assert torch.allclose(task.loss(model, changed)[0], loss, atol=1e-6)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    fixed = [b for _, b in zip(range(2), batches)]
    losses = []
    for step in range(10):
        value, _ = task.loss(model, fixed[step % 2])
        opt.zero_grad(set_to_none=True)
        value.backward()
        opt.step()
        losses.append(value.item())
    assert np.mean(losses[-2:]) < np.mean(losses[:2]) - 1.0, losses


def test_a_shared_prompt_gives_the_loss_and_gradients_of_the_full_examples(corpus, tokenizer):
    config = replace(_config(), share_prompt=True, balance_floor=0.3)
    model = build_model("tiny", tokenizer, seed=0)
    task = LlmTask(model, tokenizer, corpus, read_templates(None), config, 0, {"preset": "tiny"})
    assert task.units is not None and len(task.units) == corpus.train_scenes  # one unit per scene, repeats inside
    assert sorted(i for u in task.units for i in u) == list(range(len(task.examples)))
    batches = task.batches(Processes(), 2)
    assert len(batches) == 3
    shared = next(iter(batches))
    index = [i for u in batches.plan()[0] for i in task.units[u]]
    full = collate([task.examples[i] for i in index], task.pad_id)
    assert shared["input_ids"].numel() + shared["prefix_ids"].numel() < full["input_ids"].numel() / 3
    losses, grads = [], []
    for batch in (shared, full):
        model.zero_grad(set_to_none=True)
        loss, _ = task.loss(model, batch)
        loss.backward()
        losses.append(loss.detach())
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert torch.allclose(losses[0], losses[1], atol=1e-5), losses
    assert torch.allclose(grads[0], grads[1], atol=1e-5, rtol=1e-4)
    hybrid = LlmTask(build_model("tiny-hybrid", tokenizer, seed=0), tokenizer, corpus, read_templates(None), config, 0, {})
    assert hybrid.units is None  # linear-attention layers: one pair per unit (evaluate.shares_prompts)
    assert prompt_units([encode_example(tokenizer, "p", "q", "a", 3, None)], ["p"]) is None  # no prompt left to share


def _item(qa_type: str, value: str | None, k: int) -> QaItem:
    return QaItem(f"{qa_type}-{k}", f"s{k}", qa_type if value is not None else "imported", "p", "q", "a", value)


def test_rare_answers_are_repeated_towards_the_floor_in_training_only(qa_dataset, tokenizer):
    items = ([_item("vru", "no", k) for k in range(9)] + [_item("vru", "yes", 9)]
             + [_item("plan", f"({k}.0, 0.0, 0.00)", k) for k in range(10)] + [_item("vru", None, 10)])
    assert balance_repeats(items, 0.0, 4) == [1] * len(items)
    assert balance_repeats(items, 0.3, 4) == [1] * 9 + [3] + [1] * 11  # 1 in 10 → 3 in 12; plan and imported never
    assert balance_repeats(items, 0.9, 4)[9] == 4  # at most max_repeat
    assert balance_repeats(items, 0.3, 4, {"vru": 2}) == [2] * 9 + [6] + [1] * 11  # a type's weight, both answers
    assert balance_repeats(items, 0.0, 4, {"vru": 2}) == [2] * 10 + [1] * 11
    with pytest.raises(ConfigError):
        LlmConfig(type_repeats=(("vrus", 2),))
    roles = read_splits(qa_dataset)  # every cognitive scene: the first six hold no answer below the floor
    corpus = load_qa_corpus(qa_dataset, _config().view, roles.logs("cognitive"), roles.logs("validation"))
    repeats = balance_repeats(corpus.train, 0.3, 4)
    for qa_type in {it.qa_type for it in corpus.train} - {"plan", "imported"}:
        rows = [(it.answer_value, r) for it, r in zip(corpus.train, repeats) if it.qa_type == qa_type]
        share = Counter(v for v, _ in rows)
        for v in share:  # a rarer answer is never repeated less than a commoner one, nor one at the floor at all
            assert all(dict(rows)[v] >= dict(rows)[w] for w in share if share[w] > share[v]), (qa_type, share)
            assert dict(rows)[v] == 1 or share[v] / len(rows) < 0.3
    config = replace(_config(), balance_floor=0.3)
    task = LlmTask(build_model("tiny", tokenizer, seed=0), tokenizer, corpus, read_templates(None), config, 0, {})
    assert len(task.examples) == sum(repeats) > len(corpus.train)
    assert task.eval_items == LlmTask(task.model, tokenizer, corpus, read_templates(None), _config(), 0, {}).eval_items


def test_plan_is_compared_by_displacement_and_final_pose_hits():
    templates = read_templates(None)
    moving = ", ".join(f"({2.0 * k:.1f}, 0.0, 0.00)" for k in range(1, 9))
    still = ", ".join("(0.0, 0.0, 0.00)" for _ in range(8))
    items = [QaItem(f"p{k}", f"s{k}", "plan", "p", "q", f"My plan: {v}.", v) for k, v in enumerate((moving, moving, still))]
    near = moving.replace("(16.0, 0.0", "(17.5, 0.0")  # final pose 1.5 m off: a hit, not an exact match
    answers = [f"My plan: {near}.", "I will go.", f"My plan: {still}."]
    report = score(items, answers, np.ones(3), np.ones(3, dtype=np.int64), {"plan": still}, templates)["plan"]
    assert (report.exact, report.majority) == (pytest.approx(1 / 3), pytest.approx(1 / 3))
    assert report.plan_hit == pytest.approx(2 / 3) and report.majority_plan_hit == pytest.approx(1 / 3)
    assert report.plan_ade_share == pytest.approx(2 / 3) and report.plan_ade_m == pytest.approx(1.5 / 8 / 2)
    assert report.majority_plan_ade_m == pytest.approx(np.mean([9.0, 9.0, 0.0]))


def test_batched_greedy_decoding_equals_one_prompt_at_a_time(tokenizer):
    model = build_model("tiny", tokenizer, seed=3).eval()
    prompts = [tokenizer(t, add_special_tokens=False)["input_ids"] for t in
               ("<|im_start|>user\nStop or go?<|im_end|>\n<|im_start|>assistant\n",
                "<|im_start|>user\nIs there a vehicle ahead of you in your path?<|im_end|>\n<|im_start|>assistant\n")]
    together = greedy_answers(model, tokenizer, prompts, 6, 2, 0, 2)
    alone = [greedy_answers(model, tokenizer, [p], 6, 1, 0, 2)[0] for p in prompts]
    assert together == alone and all(together)


@pytest.fixture(scope="module")
def trained(qa_dataset, tmp_path_factory):
    """A tiny run of the job, stopped after 3 steps and resumed (``default``), and one run straight
    through (``whole``)."""
    config = tmp_path_factory.mktemp("llm_config") / "quick.toml"
    config.write_text(QUICK)
    base = ["train", "llm", "--dataset", str(qa_dataset.root), "--preset", "tiny", "--epochs", "2", "--batch-size", "2",
            "--config", str(config)]
    assert cli(base + ["--max-steps", "3"]) == 0
    run = qa_dataset.root / "models" / "llm" / "default"
    assert (run / "checkpoint").is_dir() and not (run / "metrics.json").exists()
    assert cli(base) == 0
    assert cli(base + ["--name", "whole"]) == 0
    return qa_dataset, run, base


def test_train_llm_job_reports_exports_and_resumes_bit_identically(trained, corpus, capsys):
    dataset, run, base = trained
    assert tomllib.loads(DEFAULTS.read_text())["data"]["share_prompt"]  # the defaults: a unit is a scene
    units = len({it.prompt for it in corpus.train})
    assert (run / "model.safetensors").read_bytes() == (run.parent / "whole" / "model.safetensors").read_bytes()
    assert cli(base) == 0 and "already trained" in capsys.readouterr().out
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics["per_type"]) == {"scene", "signal", "lead_vehicle", "vru", "influential", "maneuver", "stop_go", "plan"}
    for t, r in metrics["per_type"].items():
        assert r["questions"] == 2 and 0 <= r["exact"] <= 1 and 0 <= r["majority"] <= 1 and r["perplexity"] > 1, (t, r)
        assert metrics["heldout"][f"heldout_exact_{t}"] == r["exact"]
    assert metrics["corpus"]["train_scenes"] == 6 and metrics["steps"] == 2 * math.ceil(units / 2)
    assert metrics["heldout"]["heldout_ppl"] > 1 and 0 <= metrics["heldout"]["heldout_unparsed"] <= 1
    for name in ("qa_accuracy.png", "curves.png", "train_log.parquet", "tokenizer/tokenizer.json", "llm.json"):
        assert (run / name).is_file(), name
    mode = 0o666 & ~current_umask()  # safetensors alone would make its files 0600
    assert {str(p): oct(p.stat().st_mode & 0o777) for p in run.rglob("*.safetensors") if p.stat().st_mode & 0o777 != mode} == {}
    model, tokenizer = load_base(run)
    record = json.loads((run / "llm.json").read_text())
    assert model_hash(model) == record["hash"] == metrics["model"]["hash"]
    assert record["config"]["view"] == {"header": False, "objects_behind": False, "max_objects": None}
    assert record["shared_prompt"] is True
    assert tokenizer("Go.")["input_ids"] == load_base(run.parent / "whole")[1]("Go.")["input_ids"]
    assert cli(["sql", "--dataset", str(dataset.root), "SELECT count(*) FROM train_log WHERE model = 'llm'"]) == 0


def _features_files(dataset: Dataset) -> dict[str, bytes]:
    return {str(p.relative_to(dataset.root)): p.read_bytes() for p in dataset.files("llm_features")}


def test_llm_features_rows_for_every_scene_deterministic_and_streamed(trained, tmp_path):
    from clear_models.data.loader import ParquetStream
    from clear_models.llm.features import read_llm_features

    dataset, run, _ = trained
    args = ["llm-features", "--dataset", str(dataset.root), "--checkpoint", str(run), "--batch-size", "8"]
    assert cli(args) == 0
    table = dataset.read("llm_features")  # footers checked against the schema
    scenes = dataset.read("scenes", columns=["scene_token"]).column("scene_token").to_pylist()
    assert sorted(table.column("scene_token").to_pylist()) == sorted(scenes)
    load_schema("llm_features").check_shapes(table.drop_columns(["split"]), "llm_features")
    tokens, states, mask = read_llm_features(table)
    assert states.shape == (len(scenes), 1, 8, 128) and states.dtype == np.float16 and mask.all()
    row = table.slice(0, 1).to_pylist()[0]
    record = json.loads((run / "llm.json").read_text())
    assert row["model_hash"] == record["hash"] and row["prompt"].endswith("<|im_start|>assistant\n")
    assert "Driving scene." not in row["prompt"] and "system" not in row["prompt"]  # the view the model trained on
    from pipelines.llm_features import PLAN_QUESTION

    assert PLAN_QUESTION in row["prompt"]  # read in a context it trained in: a scene and a question
    first = _features_files(dataset)
    for marker in dataset.markers("llm_features"):
        dataset.retract("llm_features", marker.shard)
    assert not dataset.has_table("llm_features")
    assert cli(args) == 0
    assert _features_files(dataset) == first  # the same checkpoint and settings: the same bytes
    stream = ParquetStream.from_table(dataset, "llm_features", columns=["scene_token", "states", "mask"], seed=0)
    rows = list(stream)
    assert len(rows) == len(scenes) and rows[0]["states"].shape == (1, 8, 128) and rows[0]["mask"].shape == (8,)

    assert cli(args + ["--layers", "-1", "0", "--last-k", "4"]) == 0  # other settings redo every shard
    _, states, mask = read_llm_features(dataset.read("llm_features"))
    assert states.shape == (len(scenes), 2, 4, 128) and mask.shape == (len(scenes), 4)
    model, tokenizer = load_base(run)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01)
    save_model(model, tokenizer, tmp_path / "other")
    shutil.copy(run / "llm.json", tmp_path / "other" / "llm.json")
    assert cli(["llm-features", "--dataset", str(dataset.root), "--checkpoint", str(tmp_path / "other")]) == 0
    hashes = set(dataset.read("llm_features", columns=["model_hash"]).column("model_hash").to_pylist())
    assert hashes == {model_hash(model)} != {record["hash"]}  # a new checkpoint redoes every shard
    markers = dataset.markers("llm_features")
    assert markers and all(m.inputs["checkpoint"] == model_hash(model) for m in markers)


def test_pretrained_qwen_recipe_on_the_multimodal_layout(qa_dataset, tokenizer, tmp_path, capsys):
    """`train llm --base` on a tiny Qwen3_5ForConditionalGeneration checkpoint: the pretrained recipe's defaults,
    the non-thinking prefix, a bf16 export, and an unfinished run named as such by llm-features."""
    from safetensors import safe_open
    from transformers import Qwen3_5Config, Qwen3_5ForConditionalGeneration, Qwen3_5VisionConfig

    from clear_models.llm.tokenizer import NO_THINK

    text = build_model("tiny", tokenizer, seed=3).config
    vision = Qwen3_5VisionConfig(depth=1, hidden_size=32, intermediate_size=64, num_heads=2, out_hidden_size=128,
                                 num_position_embeddings=16)
    vl = Qwen3_5ForConditionalGeneration(Qwen3_5Config(text_config=text.to_dict(), vision_config=vision.to_dict(),
                                                       tie_word_embeddings=True))
    vl.save_pretrained(str(tmp_path / "qwen"))
    tokenizer.save_pretrained(str(tmp_path / "qwen"))
    quick = tmp_path / "quick.toml"
    quick.write_text(QUICK)
    args = ["train", "llm", "--dataset", str(qa_dataset.root), "--base", str(tmp_path / "qwen"), "--epochs", "1",
            "--batch-size", "2", "--config", str(quick), "--name", "pretrained"]
    assert cli(args + ["--max-steps", "1"]) == 0
    run = qa_dataset.root / "models" / "llm" / "pretrained"
    features = ["llm-features", "--dataset", str(qa_dataset.root), "--checkpoint", str(run)]
    capsys.readouterr()
    assert cli(features) == 2
    err = capsys.readouterr().err
    assert f"--checkpoint {run}: run not finished" in err and "--base" not in err
    settings = json.loads((run / "run.json").read_text())["settings"]
    assert settings["train"]["lr"] == 2e-5 and settings["model"]["no_think"] is True  # not the tiny model's 0.002
    assert cli(args) == 0
    with safe_open(str(run / "model.safetensors"), "pt") as f:
        assert {f.get_tensor(k).dtype for k in f.keys()} == {torch.bfloat16}
    record = json.loads((run / "llm.json").read_text())
    assert record["config"]["export_dtype"] == "bfloat16" and record["config"]["no_think"] is True
    assert cli(features) == 0
    row = qa_dataset.read("llm_features").slice(0, 1).to_pylist()[0]
    assert row["prompt"].endswith("<|im_start|>assistant\n" + NO_THINK) and row["model_hash"] == record["hash"]
