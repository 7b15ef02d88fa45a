"""``clear-data train <model>``: one command for every network, over the shared loop.

Settings come from ``pipelines/configs/train_<model>.toml`` (``[model]`` preset and sizes,
``[train]`` the loop, ``[data]`` what to read), a ``--config`` TOML layered over it, then flags.
A run lives in ``DATASET/models/<model>/<run>/``: ``run.json`` (resolved settings, and what it
was trained on: ``data`` — splits fingerprint, role, logs, validation logs — and ``upstream`` — the
sha256 of every model it consumed; ``clear_models.train.provenance``), checkpoints,
``train_log.parquet``, ``curves.png``, ``metrics.json`` (figures on the validation logs), the
exported weights and the model's own figures. Each network's job module gives ``run_inputs`` (its
role's logs and its upstream models) and the training function, which reads only those logs.
Rerunning a finished run with the same settings and inputs does nothing; an interrupted one resumes
from its last checkpoint; other settings, logs or upstream models under the same run name are
refused (``--restart`` starts it over). A run that fails before its first checkpoint leaves nothing.
"""

from __future__ import annotations

import json
import shutil
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Callable

import torch

from clear_data.errors import ConfigError, NoDataError
from clear_data.tables import Dataset, write_json
from clear_models.train.checkpoint import latest_checkpoint
from clear_models.train.config import TrainConfig
from clear_models.train.distributed import Processes, barrier, setup, teardown
from clear_models.train.loop import METRICS_FILE
from clear_models.train.provenance import RUN_FILE
from pipelines.models import MODELS


def runner(model: str) -> tuple[Callable, Callable]:
    """(run_inputs, train) of a network's job module."""
    import importlib

    if model not in MODELS:
        raise ConfigError(f"train: unknown model {model!r} (have {', '.join(MODELS)})")
    module_name, name = MODELS[model]
    module = importlib.import_module(module_name)
    return module.run_inputs, getattr(module, name)


@dataclass(frozen=True)
class TrainJob:
    dataset: Path
    model: str
    run: str = "default"
    settings: dict = field(default_factory=dict)  # {"model": {...}, "train": {...}, "data": {...}}
    restart: bool = False
    progress: bool = True

    @property
    def run_dir(self) -> Path:
        return Path(self.dataset) / "models" / self.model / self.run

    @property
    def train(self) -> TrainConfig:
        raw = dict(self.settings.get("train", {}))
        if "betas" in raw:
            raw["betas"] = tuple(raw["betas"])
        return TrainConfig(**raw)


@dataclass(frozen=True)
class TrainSummary:
    model: str
    run_dir: Path
    skipped: bool
    finished: bool
    steps: int
    seconds: float
    heldout: dict
    lines: tuple[str, ...] = ()
    main: bool = True  # rank 0 (or a single process): the one that reports

    def render(self) -> str:
        if self.skipped:
            head = f"train {self.model}: {self.run_dir} already trained with these settings"
        else:
            state = "done" if self.finished else "stopped (resume by rerunning)"
            head = f"train {self.model}: {state} after {self.steps} steps in {self.seconds:.1f} s → {self.run_dir}"
        figures = [f"  {k}: {v:.4f}" if isinstance(v, float) else f"  {k}: {v}" for k, v in self.heldout.items()
                   if not isinstance(v, (list, dict))]
        return "\n".join([head, *figures, *self.lines])


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_settings(model: str, path: Path | None = None, overrides: dict | None = None) -> dict:
    """Defaults of ``configs/train_<model>.toml`` ← (for ``train llm --base``, the pretrained-model recipe
    ``configs/train_llm_base.toml``) ← ``path`` ← ``overrides`` (None values ignored)."""
    configs = resources.files("pipelines").joinpath("configs")
    defaults = tomllib.loads(configs.joinpath(f"train_{model}.toml").read_text())
    if model == "llm" and (overrides or {}).get("model", {}).get("base"):
        defaults = _merge(defaults, tomllib.loads(configs.joinpath("train_llm_base.toml").read_text()))
    if path is not None:
        try:
            defaults = _merge(defaults, tomllib.loads(Path(path).read_text()))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--config {path}: {exc}") from None
    for section, values in (overrides or {}).items():
        defaults = _merge(defaults, {section: {k: v for k, v in values.items() if v is not None}})
    return defaults


def prepare_run(job: TrainJob, processes: Processes, inputs: dict) -> bool:
    """Check the run directory against the settings and inputs; True when the run is already finished."""
    train = job.settings.get("train", {})
    where = {"max_steps", "device"}  # when to pause and where to run, not what is trained
    identity = {**job.settings, "train": {k: v for k, v in train.items()
                                          if k not in where and not (k == "dtype" and v == "float32")}}
    run_dir = job.run_dir
    wanted = json.loads(json.dumps({"model": job.model, "run": job.run, "settings": identity, **inputs}))
    existing = run_dir / RUN_FILE
    if job.restart and processes.is_main:
        shutil.rmtree(run_dir, ignore_errors=True)
    elif existing.is_file():
        recorded = json.loads(existing.read_text())
        if recorded != wanted:
            what = next((w for key, w in (("settings", "other settings"), ("data", "other logs or another split"),
                                          ("upstream", "other upstream models")) if recorded.get(key) != wanted.get(key)),
                        "another configuration")
            raise ConfigError(f"{run_dir}: run {job.run!r} was started with {what}; use another --name or --restart to "
                              "start it over")
        if (run_dir / METRICS_FILE).is_file():
            return True
    if processes.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(existing, wanted)
    return False


def discard_unstarted(run_dir: Path) -> None:
    """A run stopped before its first checkpoint (bad data, no full batch, Ctrl-C while loading) leaves nothing,
    so the next attempt, with any settings, starts clean."""
    if latest_checkpoint(run_dir) is None and not (run_dir / METRICS_FILE).is_file():
        shutil.rmtree(run_dir, ignore_errors=True)


def record_validation(run_dir: Path, data: dict) -> dict:
    """Say in ``metrics.json`` what its held-out figures were measured on: the validation logs of the split."""
    metrics = json.loads((run_dir / METRICS_FILE).read_text())
    metrics["heldout_on"] = {"role": "validation", "logs": data["validation_logs"], "splits": data["splits"],
                             "shared": data["shared"]}
    write_json(run_dir / METRICS_FILE, metrics)
    return metrics


def run(job: TrainJob) -> TrainSummary:
    run_inputs, train_model = runner(job.model)
    if not Path(job.dataset).is_dir():
        raise NoDataError(f"{job.dataset}: no such dataset directory")
    dataset = Dataset(job.dataset)
    inputs = run_inputs(job, dataset)  # {"data": …, "upstream": …}: the logs it may read, the models it consumes
    processes = setup(job.train.device)
    try:
        done = prepare_run(job, processes, inputs) if processes.is_main else None
        barrier(processes)
        if done is None:  # the other ranks read what rank 0 prepared
            done = prepare_run(job, processes, inputs)
        if done:
            metrics = json.loads((job.run_dir / METRICS_FILE).read_text())
            return TrainSummary(job.model, job.run_dir, True, True, metrics.get("steps", 0), 0.0, metrics.get("heldout", {}),
                                main=processes.is_main)
        torch.manual_seed(job.train.seed)
        torch.use_deterministic_algorithms(True)
        start = time.perf_counter()
        try:
            result, lines = train_model(job, dataset, processes, inputs["data"])
        except BaseException:
            if processes.is_main:
                discard_unstarted(job.run_dir)
            raise
        barrier(processes)
        metrics = record_validation(job.run_dir, inputs["data"]) if result.finished and processes.is_main else {}
        return TrainSummary(job.model, job.run_dir, False, result.finished, result.steps, time.perf_counter() - start,
                            metrics.get("heldout", result.final_metrics), tuple(lines), processes.is_main)
    finally:
        teardown(processes)
