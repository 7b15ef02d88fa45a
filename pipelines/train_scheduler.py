"""``clear-data train scheduler``: the Adaptive Scheduler on H_LLM (or visual features) against k_opt of the contrastive
logs' decoder-made pools; measured on the validation logs' (``pipelines.contrastive``)."""

from __future__ import annotations

import json

import numpy as np

from clear_data.errors import ConfigError
from clear_data.tables import Dataset, write_json
from clear_models.decoder.generator import SPEC as DECODER
from clear_models.metrics import confusion
from clear_models.scheduler.config import preset
from clear_models.scheduler.data import load_scheme_labels
from clear_models.scheduler.task import SchedulerTask
from clear_models.train.distributed import Processes
from clear_models.train.loop import METRICS_FILE, TrainResult, train
from pipelines import contrastive
from pipelines.contrastive import decoder_dir, memory_of, pooled_tokens

run_inputs = contrastive.run_inputs  # the contrastive logs, the decoder whose pools and the LLM whose H_LLM it learns


def train_scheduler(job, dataset: Dataset, processes: Processes, logs: dict) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    generator = data.get("generator", "clear-decoder")
    train_tokens, held_tokens = pooled_tokens(dataset, generator, logs)
    if generator == DECODER.name:
        check_pools_decoder(dataset, decoder_dir(job, dataset), train_tokens + held_tokens)
    labels = load_scheme_labels(dataset, generator)
    row_of = {t: i for i, t in enumerate(labels.tokens)}
    train_rows, held_rows = (np.array([row_of[t] for t in tokens], np.int64) for tokens in (train_tokens, held_tokens))
    memory = memory_of(job, dataset, train_tokens + held_tokens)
    task = SchedulerTask((memory.take(np.arange(len(train_rows))), labels.take(train_rows)),
                         (memory.take(np.arange(len(train_rows), len(memory.tokens))), labels.take(held_rows)), config,
                         job.train.seed)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  scenes: {len(train_rows)} of {len(logs['logs'])} contrastive logs for training, {len(held_rows)} of "
             f"{len(logs['validation_logs'])} validation logs; {len(labels.alphas)} schemes; memory {memory.source}"]
    if result.finished and processes.is_main:
        chosen = task.choose(task.model, task.held_memory)
        matrix = confusion(task.held_labels.k_opt, chosen, len(labels.alphas))
        metrics = json.loads((job.run_dir / METRICS_FILE).read_text())
        metrics["confusion"] = {"schemes": [f"a{a:.1f}/N{n}" for a, n in zip(labels.alphas, labels.sizes)],
                                "rows_k_opt_cols_chosen": matrix.tolist()}
        write_json(job.run_dir / METRICS_FILE, metrics)
        lines.append(f"  figures: {plot_scheme_confusion(job.run_dir, matrix, labels)}, {job.run_dir / 'curves.png'}")
    return result, lines


def check_pools_decoder(dataset: Dataset, run_dir, tokens: list[str]) -> None:
    """The clear-decoder pools of ``tokens`` were made by the decoder of ``run_dir`` (its weights' hash in every row)."""
    import pyarrow.dataset as ds

    expected = DECODER.build(dataset, {"checkpoint": str(run_dir)}).checkpoint
    made_by = set(dataset.read("candidates", columns=["checkpoint"], filter=(ds.field("generator") == DECODER.name)
                               & ds.field("scene_token").isin(tokens)).column("checkpoint").to_pylist())
    if made_by != {expected}:
        raise ConfigError(f"{dataset.root}: the clear-decoder pools were made by checkpoint(s) {sorted(made_by)[:2]}, not "
                          f"the decoder of {run_dir} ({expected[:16]}…); rerun `clear-data pools --generator clear-decoder`")


def plot_scheme_confusion(run_dir, matrix: np.ndarray, labels) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [f"α{a:.1f}/N{n}" for a, n in zip(labels.alphas, labels.sizes)]
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.imshow(matrix, cmap="Blues")
    for (i, j), v in np.ndenumerate(matrix):
        if v:
            ax.text(j, i, str(v), ha="center", va="center", fontsize=6)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=6)
    ax.set_yticks(range(len(names)), names, fontsize=6)
    ax.set_xlabel("scheme chosen by the scheduler")
    ax.set_ylabel("k_opt (validation scenes)")
    fig.tight_layout()
    path = run_dir / "k_opt_confusion.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
