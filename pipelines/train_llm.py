"""``clear-data train llm``: full fine-tuning of the cognition LLM on the ``qa`` table.

``--preset tiny`` (the default) builds a tiny Qwen 3.5 from a config in code and a byte-level BPE
trained on the training split's QA texts (deterministic; saved in ``<run>/tokenizer/`` and
reused on resume); ``--base DIR`` loads a local Qwen 3.5 checkpoint and its tokenizer instead
(nothing is downloaded). Held-out figures: exact match per question type against the grounded
answers beside the majority-answer baseline, answer perplexity (clear_models/llm/evaluate.py),
in ``metrics.json`` (``per_type``) and ``qa_accuracy.png``. The run directory is the exported
model: ``load_base(<run>)`` reads it, ``llm.json`` holds its hash and the prompt view that
``clear-data llm-features`` must use.

The answers are read back with the QA templates; a ``qa`` table written with other phrasings
(``clear-data qa --templates``) needs the same file here (``[data] templates``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import torch

from clear_data.errors import ConfigError
from clear_data.qa.table import STAGE as QA_STAGE
from clear_data.splits import read_splits
from clear_data.tables import Dataset, write_json
from clear_models.llm.config import LlmConfig, from_settings
from clear_models.llm.corpus import QaCorpus, load_qa_corpus
from clear_models.llm.evaluate import HIT_M
from clear_models.llm.model import build_model, describe, load_base, model_hash
from clear_models.llm.report import ACCURACY_PNG, plot_accuracy
from clear_models.llm.task import LlmTask, tokenizer_texts
from clear_models.llm.tokenizer import load_tokenizer, save_tokenizer, train_tokenizer
from clear_models.train.distributed import Processes
from clear_models.train.loop import METRICS_FILE, TrainResult, train
from pipelines.qa import read_templates

TOKENIZER_DIR = "tokenizer"


def model_and_tokenizer(config: LlmConfig, corpus: QaCorpus, run_dir: Path, seed: int, is_main: bool):
    """(model, tokenizer, origin) of the run: a local checkpoint, or a preset with its BPE."""
    if config.base is not None:
        model, tokenizer = load_base(Path(config.base))
        return model, tokenizer, {"base": str(config.base), "base_hash": model_hash(model)}
    saved = run_dir / TOKENIZER_DIR
    if (saved / "tokenizer.json").is_file():
        tokenizer = load_tokenizer(saved)
    else:
        tokenizer = train_tokenizer(tokenizer_texts(list(corpus.train), config.system), config.vocab_size)
        if is_main:
            save_tokenizer(tokenizer, saved)
    return build_model(config.preset, tokenizer, seed=seed), tokenizer, {"preset": config.preset, "seed": seed}


def check_templates(dataset: Dataset, templates) -> None:
    recorded = dataset.manifest().get("stages", {}).get(QA_STAGE.name, {}).get("templates")
    if recorded is not None and recorded != templates.digest:
        raise ConfigError(f"{dataset.root}: its qa table was written with other phrasings (templates {recorded[:12]}…) than "
                          f"the ones given ({templates.digest[:12]}…); set [data] templates to that file")


ROLE = "cognitive"


def run_inputs(job, dataset: Dataset) -> dict:
    roles = read_splits(dataset)
    roles.require(dataset.root, ROLE, "validation")
    return {"data": roles.data(ROLE), "upstream": {}}


def train_llm(job, dataset: Dataset, processes: Processes, logs: dict) -> tuple[TrainResult, list[str]]:
    config = from_settings(job.settings)
    data = job.settings.get("data", {})
    templates = read_templates(Path(data["templates"]) if data.get("templates") else None)
    check_templates(dataset, templates)
    corpus = load_qa_corpus(dataset, config.view, logs["logs"], logs["validation_logs"], config.imported,
                            config.max_train_scenes)
    model, tokenizer, origin = model_and_tokenizer(config, corpus, job.run_dir, job.train.seed, processes.is_main)
    if config.gradient_checkpointing:  # activations recomputed in backward: a real-size model's memory on a GPU
        model.gradient_checkpointing_enable()
    task = LlmTask(model, tokenizer, corpus, templates, config, job.train.seed, origin)
    sizes = describe(model)
    lengths = sorted(len(e) for e in task.examples)
    units = (f"{len(task.units):,} scenes sharing their prompt" if task.units is not None
             else f"{len(task.examples):,} QA pairs (no prompt sharing)")
    lines = [f"  qa: {corpus.counts()}; {sizes['parameters']:,} parameters, vocabulary {sizes['vocab_size']}; "
             f"tokens per example median {lengths[len(lengths) // 2]}, max {lengths[-1]}; batch units: {units}"]
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    if result.finished and processes.is_main:
        if task.last_reports is None:  # resumed after the last evaluation: score the exported model again
            with torch.no_grad():
                task.evaluate(task.model.eval())
        reports = task.last_reports
        metrics_path = job.run_dir / METRICS_FILE
        metrics = json.loads(metrics_path.read_text())
        metrics["per_type"] = {t: asdict(r) for t, r in reports.items()}
        metrics["corpus"] = corpus.counts()
        metrics["model"] = {**sizes, "hash": json.loads((job.run_dir / "llm.json").read_text())["hash"], **origin}
        metrics["samples"] = task.last_samples
        write_json(metrics_path, metrics)
        plot_accuracy(job.run_dir, reports, f"llm / {job.run}: held-out exact match per question type "
                                            f"({corpus.heldout_scenes} scenes of the validation logs)")
        lines.append(f"  {'type':<13} {'n':>4} {'model':>6} {'majority':>8} {'ppl':>6}")
        for t, r in reports.items():
            extra = (f"  plan ADE {r.plan_ade_m:.2f} m ({100 * r.plan_ade_share:.0f}% of answers hold 8 poses) vs "
                     f"majority {r.majority_plan_ade_m:.2f} m; final pose within {HIT_M:g} m {r.plan_hit:.3f} vs "
                     f"majority {r.majority_plan_hit:.3f}" if r.plan_ade_m is not None else "")
            lines.append(f"  {t:<13} {r.questions:>4} {r.exact:>6.3f} {r.majority:>8.3f} {r.perplexity:>6.2f}{extra}")
        lines.append(f"  figures: {job.run_dir / ACCURACY_PNG}, {job.run_dir / 'curves.png'}")
    return result, lines
