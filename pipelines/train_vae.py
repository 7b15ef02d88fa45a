"""``clear-data train vae``: the trajectory VAE with its maneuver head, on the generative logs' experts and positives
and the vocabularies; measured on the validation logs' experts."""

from __future__ import annotations

import json

from clear_data.splits import read_splits
from clear_data.splits.table import check_trajectory_space
from clear_data.tables import Dataset, write_json
from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_models.metrics import confusion
from clear_models.train.distributed import Processes
from clear_models.train.loop import METRICS_FILE, TrainResult, train
from clear_models.vae.config import preset
from clear_models.vae.data import load_corpus
from clear_models.vae.report import plot_confusion, plot_latents
from clear_models.vae.task import VaeTask

ROLE = "generative"


def run_inputs(job, dataset: Dataset) -> dict:
    roles = read_splits(dataset)
    roles.require(dataset.root, ROLE, "validation")
    check_trajectory_space(dataset, roles)
    return {"data": roles.data(ROLE), "upstream": {}}


def train_vae(job, dataset: Dataset, processes: Processes, logs: dict) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    corpus = load_corpus(dataset, logs["logs"], logs["validation_logs"], data.get("positives", True),
                         data.get("vocabulary", True))
    task = VaeTask(corpus, config, job.train.seed)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  trajectories: {corpus.train.counts()} of {len(logs['logs'])} generative logs for training, "
             f"{len(corpus.heldout)} experts of {len(logs['validation_logs'])} validation logs"]
    if result.finished and processes.is_main:
        errors, predicted, codes = task.predict(task.model, corpus.heldout.poses)
        matrix = confusion(corpus.heldout.maneuver, predicted, len(MANEUVER_NAMES))
        metrics_path = job.run_dir / METRICS_FILE
        metrics = json.loads(metrics_path.read_text())
        present = [i for i in range(len(MANEUVER_NAMES)) if matrix[i].sum()]
        metrics["confusion"] = {"classes": [MANEUVER_NAMES[i] for i in present],
                                "rows_true_cols_predicted": matrix[present][:, present].tolist()}
        metrics["per_class_accuracy"] = {MANEUVER_NAMES[i]: float(matrix[i, i] / matrix[i].sum()) for i in present}
        metrics["trajectories"] = {**corpus.train.counts(), "heldout_experts": len(corpus.heldout)}
        write_json(metrics_path, metrics)
        plot_latents(job.run_dir, codes, corpus.heldout.maneuver,
                     f"VAE latents of {len(codes)} validation expert futures (z = {config.latent_dim}, 2 PCs)")
        plot_confusion(job.run_dir, matrix)
        lines.append(f"  figures: {job.run_dir / 'latents.png'}, {job.run_dir / 'confusion.png'}, {job.run_dir / 'curves.png'}")
    return result, lines
