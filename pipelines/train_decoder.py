"""``clear-data train decoder``: the CLEAR decoder on the generative logs' features, positives and expert futures,
with the frozen VAE encoder (``[data] vae``) and PCA basis; measured on the validation logs; Figure 2 drawn at the end."""

from __future__ import annotations

from clear_data.errors import NoDataError
from clear_data.splits import read_splits
from clear_data.splits.table import check_trajectory_space
from clear_data.tables import Dataset
from clear_data.trajectory.tables import load_basis
from clear_models.data.scenes import feature_tokens, load_scene_index
from clear_models.decoder.config import DriftConfig, preset
from clear_models.decoder.figure import plot_figure2
from clear_models.decoder.task import DecoderTask
from clear_models.train.checkpoint import run_directory, weights_sha256
from clear_models.train.distributed import Processes
from clear_models.train.loop import TrainResult, train
from clear_models.vae.model import load_encoder

ROLE = "generative"


def _vae_dir(job, dataset: Dataset):
    return run_directory(dataset.root, "vae", job.settings.get("data", {}).get("vae", "default"))


def run_inputs(job, dataset: Dataset) -> dict:
    roles = read_splits(dataset)
    roles.require(dataset.root, ROLE, "validation")
    check_trajectory_space(dataset, roles)
    return {"data": roles.data(ROLE), "upstream": {"vae": weights_sha256(_vae_dir(job, dataset))}}


def train_decoder(job, dataset: Dataset, processes: Processes, logs: dict) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    drift = DriftConfig(**job.settings.get("drift", {}))
    encoder_name = data.get("encoder", "bev")
    vae_dir = _vae_dir(job, dataset)
    vae = load_encoder(vae_dir)
    index = load_scene_index(dataset, with_positives=True, max_positives=data.get("max_positives", 32))
    have = feature_tokens(dataset, encoder_name)
    train_logs, validation_logs = set(logs["logs"]), set(logs["validation_logs"])
    train_tokens = [t for t, log in zip(index.tokens, index.log) if log in train_logs and t in have]
    heldout_tokens = [t for t, log in zip(index.tokens, index.log) if log in validation_logs and t in have]
    if not train_tokens or not heldout_tokens:
        raise NoDataError(f"{dataset.root}: {len(train_tokens)} scenes of generative logs and {len(heldout_tokens)} of "
                          f"validation logs with {encoder_name} features; need both")
    task = DecoderTask(dataset, index, encoder_name, train_tokens, heldout_tokens, vae, load_basis(dataset), config,
                       drift, job.train.seed, job.run_dir, str(vae_dir), data.get("eval_candidates", 16),
                       processes.is_main)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  scenes: {len(train_tokens)} of {len(train_logs)} generative logs for training, {len(heldout_tokens)} of "
             f"{len(validation_logs)} validation logs; target {drift.target}, "
             f"N = {drift.candidates}, VAE {vae_dir}"]
    if result.finished and processes.is_main:
        figure = plot_figure2(job.run_dir, job.train.eval_every_epochs)
        lines.append(f"  figures: {figure}, {job.run_dir / 'curves.png'}")
    return result, lines
