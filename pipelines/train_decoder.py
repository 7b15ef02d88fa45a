"""``clear-data train decoder``: the CLEAR decoder on the features, positives and expert futures, with the
frozen VAE encoder (``[data] vae``) and PCA basis; Figure 2 drawn at the end."""

from __future__ import annotations

from clear_data.errors import NoDataError
from clear_data.tables import Dataset
from clear_data.trajectory.tables import load_basis
from clear_models.data.scenes import feature_tokens, load_scene_index
from clear_models.decoder.config import DriftConfig, preset
from clear_models.decoder.figure import plot_figure2
from clear_models.decoder.task import DecoderTask
from clear_models.train.checkpoint import run_directory
from clear_models.train.distributed import Processes
from clear_models.train.loop import TrainResult, train
from clear_models.vae.model import load_encoder


def train_decoder(job, dataset: Dataset, processes: Processes) -> tuple[TrainResult, list[str]]:
    model = dict(job.settings.get("model", {}))
    data = job.settings.get("data", {})
    config = preset(model.pop("preset", "small"), **model)
    drift = DriftConfig(**job.settings.get("drift", {}))
    encoder_name = data.get("encoder", "bev")
    vae_dir = run_directory(dataset.root, "vae", data.get("vae", "default"))
    vae = load_encoder(vae_dir)
    index = load_scene_index(dataset, with_positives=True, max_positives=data.get("max_positives", 32))
    have = feature_tokens(dataset, encoder_name)
    held = index.heldout(data.get("heldout_fraction", 0.1))
    train_tokens = [t for t, h in zip(index.tokens, held) if not h and t in have]
    heldout_tokens = [t for t, h in zip(index.tokens, held) if h and t in have]
    if not train_tokens or not heldout_tokens:
        raise NoDataError(f"{dataset.root}: {len(train_tokens)} training and {len(heldout_tokens)} held-out scenes with "
                          f"{encoder_name} features; need both")
    task = DecoderTask(dataset, index, encoder_name, train_tokens, heldout_tokens, vae, load_basis(dataset), config,
                       drift, job.train.seed, job.run_dir, str(vae_dir), data.get("eval_candidates", 16),
                       processes.is_main)
    result = train(task, job.train, job.run_dir, job.run, processes, progress=job.progress)
    lines = [f"  scenes: {len(train_tokens)} for training, {len(heldout_tokens)} held out; target {drift.target}, "
             f"N = {drift.candidates}, VAE {vae_dir}"]
    if result.finished and processes.is_main:
        figure = plot_figure2(job.run_dir, job.train.eval_every_epochs)
        lines.append(f"  figures: {figure}, {job.run_dir / 'curves.png'}")
    return result, lines
