"""``clear-data train scheduler``: the Adaptive Scheduler on H_LLM (or visual features) against k_opt."""

from __future__ import annotations

import json

import numpy as np

from clear_data.tables import Dataset, write_json
from clear_data.tables.splits import heldout_mask
from clear_models.data.memory import scene_memory
from clear_models.metrics import confusion
from clear_models.scheduler.config import preset
from clear_models.scheduler.data import load_scheme_labels
from clear_models.scheduler.task import SchedulerTask
from clear_models.train.distributed import Processes
from clear_models.train.loop import METRICS_FILE, TrainResult, train


def train_scheduler(job, dataset: Dataset, processes: Processes) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    labels = load_scheme_labels(dataset, data.get("generator", "clear-decoder"))
    memory = scene_memory(dataset, data.get("memory", "llm"), labels.tokens, data.get("encoder", "bev"))
    held = heldout_mask(labels.tokens, data.get("heldout_fraction", 0.1))
    train_rows, held_rows = np.flatnonzero(~held), np.flatnonzero(held)
    task = SchedulerTask((memory.take(train_rows), labels.take(train_rows)),
                         (memory.take(held_rows), labels.take(held_rows)), config, job.train.seed)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  scenes: {len(train_rows)} for training, {len(held_rows)} held out; {len(labels.alphas)} schemes; "
             f"memory {memory.source}"]
    if result.finished and processes.is_main:
        chosen = task.choose(task.model, task.held_memory)
        matrix = confusion(task.held_labels.k_opt, chosen, len(labels.alphas))
        metrics = json.loads((job.run_dir / METRICS_FILE).read_text())
        metrics["confusion"] = {"schemes": [f"a{a:.1f}/N{n}" for a, n in zip(labels.alphas, labels.sizes)],
                                "rows_k_opt_cols_chosen": matrix.tolist()}
        write_json(job.run_dir / METRICS_FILE, metrics)
        lines.append(f"  figures: {plot_scheme_confusion(job.run_dir, matrix, labels)}, {job.run_dir / 'curves.png'}")
    return result, lines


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
    ax.set_ylabel("k_opt (held-out scenes)")
    fig.tight_layout()
    path = run_dir / "k_opt_confusion.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
