"""``clear-data train <model>``: one command for every network, over the shared loop.

Settings come from ``pipelines/configs/train_<model>.toml`` (``[model]`` preset and sizes,
``[train]`` the loop, ``[data]`` what to read), a ``--config`` TOML layered over it, then flags.
A run lives in ``DATASET/models/<model>/<run>/``: ``run.json`` (resolved settings), checkpoints,
``train_log.parquet``, ``curves.png``, ``metrics.json`` (held-out figures), the exported weights
and the model's own figures. Rerunning a finished run with the same settings does nothing; an
interrupted one resumes from its last checkpoint; other settings under the same run name are
refused (``--restart`` starts it over).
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
from clear_models.train.config import TrainConfig
from clear_models.train.distributed import Processes, barrier, setup, teardown
from clear_models.train.loop import METRICS_FILE
from pipelines.models import MODELS

RUN_FILE = "run.json"


def runner(model: str) -> Callable:
    import importlib

    if model not in MODELS:
        raise ConfigError(f"train: unknown model {model!r} (have {', '.join(MODELS)})")
    module, name = MODELS[model]
    return getattr(importlib.import_module(module), name)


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
    """Defaults of ``configs/train_<model>.toml`` ← ``path`` ← ``overrides`` (None values ignored)."""
    defaults = tomllib.loads(resources.files("pipelines").joinpath(f"configs/train_{model}.toml").read_text())
    if path is not None:
        try:
            defaults = _merge(defaults, tomllib.loads(Path(path).read_text()))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--config {path}: {exc}") from None
    for section, values in (overrides or {}).items():
        defaults = _merge(defaults, {section: {k: v for k, v in values.items() if v is not None}})
    return defaults


def prepare_run(job: TrainJob, processes: Processes) -> bool:
    """Check the run directory against the settings; True when the run is already finished."""
    identity = {**job.settings, "train": {k: v for k, v in job.settings.get("train", {}).items() if k != "max_steps"}}
    run_dir, wanted = job.run_dir, {"model": job.model, "run": job.run, "settings": identity}  # max_steps: when to pause
    existing = run_dir / RUN_FILE
    if job.restart and processes.is_main:
        shutil.rmtree(run_dir, ignore_errors=True)
    elif existing.is_file():
        recorded = json.loads(existing.read_text())
        if recorded != json.loads(json.dumps(wanted)):
            raise ConfigError(f"{run_dir}: run {job.run!r} was started with other settings; use another --name or "
                              "--restart to start it over")
        if (run_dir / METRICS_FILE).is_file():
            return True
    if processes.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json(existing, wanted)
    return False


def run(job: TrainJob) -> TrainSummary:
    train_model = runner(job.model)
    if not Path(job.dataset).is_dir():
        raise NoDataError(f"{job.dataset}: no such dataset directory")
    processes = setup()
    try:
        done = prepare_run(job, processes) if processes.is_main else None
        barrier(processes)
        if done is None:  # the other ranks read what rank 0 prepared
            done = prepare_run(job, processes)
        if done:
            metrics = json.loads((job.run_dir / METRICS_FILE).read_text())
            return TrainSummary(job.model, job.run_dir, True, True, metrics.get("steps", 0), 0.0, metrics.get("heldout", {}),
                                main=processes.is_main)
        torch.manual_seed(job.train.seed)
        torch.use_deterministic_algorithms(True)
        start = time.perf_counter()
        result, lines = train_model(job, Dataset(job.dataset), processes)
        barrier(processes)
        metrics = json.loads((job.run_dir / METRICS_FILE).read_text()) if result.finished else {}
        return TrainSummary(job.model, job.run_dir, False, result.finished, result.steps, time.perf_counter() - start,
                            metrics.get("heldout", result.final_metrics), tuple(lines), processes.is_main)
    finally:
        teardown(processes)
