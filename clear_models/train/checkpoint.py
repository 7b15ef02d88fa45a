"""Checkpoints as safetensors + JSON: weights, optimiser moments, random-generator states, loader position.

A run directory (``DATASET/models/<model>/<run>/``) holds the exported model (``model.safetensors``
+ ``config.json``) and ``checkpoint/`` — everything a resumed run needs to continue as if never
stopped: ``model.safetensors``, ``optimizer.safetensors`` (every tensor of the optimiser state,
keyed ``state.<param>.<name>``), ``rng.safetensors`` (torch's global generator and the task's own),
``state.json`` (step, epoch, param groups, batch-source state, task state, log rows so far).
A checkpoint is written into ``checkpoint.tmp/`` and swapped in by renames, so a kill at any
moment leaves the previous checkpoint or the new one, never a mix.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, load_model, save_file, save_model

from clear_data.tables import write_json
from clear_data.tables.files import follow_umask

CHECKPOINT = "checkpoint"


@dataclass
class TrainingState:
    step: int
    epoch: int  # the epoch in progress (or the next one, at an epoch boundary)
    batches: dict  # the batch source's state_dict
    task: dict  # the task's JSON state (besides its generator)
    log: list[dict]  # train_log rows so far


def _flatten_optimizer(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    raw = optimizer.state_dict()
    tensors, scalars = {}, {}
    for index, entry in raw["state"].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{index}.{name}"] = value.detach().clone().contiguous()
            else:
                scalars[f"{index}.{name}"] = value
    return tensors, {"param_groups": raw["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        state.setdefault(int(index), {})[name] = value
    for key, value in meta["scalars"].items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(run_dir: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, state: TrainingState,
                    generator: torch.Generator | None) -> Path:
    run_dir = Path(run_dir)
    tmp, final, old = run_dir / (CHECKPOINT + ".tmp"), run_dir / CHECKPOINT, run_dir / (CHECKPOINT + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_model(model, str(tmp / "model.safetensors"))
    tensors, meta = _flatten_optimizer(optimizer)
    save_file(tensors, str(tmp / "optimizer.safetensors"))
    rng = {"torch": torch.get_rng_state()}
    if generator is not None:
        rng["task"] = generator.get_state()
    save_file(rng, str(tmp / "rng.safetensors"))
    write_json(tmp / "state.json", {"step": state.step, "epoch": state.epoch, "batches": state.batches,
                                    "task": state.task, "log": state.log, "optimizer": meta})
    follow_umask(tmp)  # safetensors writes 0600
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint to resume from (the previous one if a swap was cut short), or None."""
    for name in (CHECKPOINT, CHECKPOINT + ".old"):
        path = Path(run_dir) / name
        if (path / "state.json").is_file():
            return path
    return None


def load_checkpoint(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    generator: torch.Generator | None) -> TrainingState:
    path = Path(path)
    load_model(model, str(path / "model.safetensors"))
    raw = json.loads((path / "state.json").read_text())
    optimizer.load_state_dict(_unflatten_optimizer(load_file(str(path / "optimizer.safetensors")), raw["optimizer"]))
    rng = load_file(str(path / "rng.safetensors"))
    torch.set_rng_state(rng["torch"])
    if generator is not None and "task" in rng:
        generator.set_state(rng["task"])
    return TrainingState(raw["step"], raw["epoch"], raw["batches"], raw["task"], raw["log"])


def export_model(run_dir: Path, model: torch.nn.Module, config: dict, name: str = "model") -> Path:
    """``<name>.safetensors`` + ``<name>.json`` (config) in the run directory: what later stages load."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / f".{name}.safetensors.tmp"
    save_model(model, str(tmp))
    follow_umask(tmp)  # safetensors writes 0600
    tmp.rename(run_dir / f"{name}.safetensors")
    write_json(run_dir / f"{name}.json", config)
    return run_dir / f"{name}.safetensors"


def run_directory(root: Path, model: str, name: str) -> Path:
    """A run named on the command line or in a config: a path (anything with a folder in it, or an existing
    directory) as given, else the run of that name under ``DATASET/models/<model>/``."""
    path = Path(name)
    return path if len(path.parts) > 1 or path.is_absolute() or path.is_dir() else Path(root) / "models" / model / name


def weights_sha256(run_dir: Path) -> str:
    """sha256 of a run's exported weights as files: ``model.safetensors``, or a sharded export's index and
    every shard it names (transformers' layout). The id ``run.json`` ``upstream`` records."""
    from clear_data.errors import NoDataError
    from clear_data.tables import sha256_file

    run_dir = Path(run_dir)
    single, index = run_dir / "model.safetensors", run_dir / "model.safetensors.index.json"
    if single.is_file():
        return sha256_file(single)
    if index.is_file():
        shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        h = hashlib.sha256(sha256_file(index).encode())
        for shard in shards:
            h.update(f"{shard}:{sha256_file(run_dir / shard)}".encode())
        return h.hexdigest()
    raise NoDataError(f"{run_dir}: no exported weights (model.safetensors); train it first")


def read_exported(run_dir: Path, name: str = "model") -> dict:
    """The JSON config an export wrote (``<name>.json``); a named error when the run has not exported it."""
    from clear_data.errors import NoDataError

    path = Path(run_dir) / f"{name}.json"
    if not path.is_file() or not (Path(run_dir) / f"{name}.safetensors").is_file():
        raise NoDataError(f"{run_dir}: no exported {name} ({name}.json + {name}.safetensors); train it first")
    return json.loads(path.read_text())


def load_exported(module: torch.nn.Module, run_dir: Path, name: str = "model") -> torch.nn.Module:
    load_model(module, str(Path(run_dir) / f"{name}.safetensors"))
    return module


def model_hash(model) -> str:
    """sha256 over parameter names, dtypes, shapes and bytes (the id that rows made by a model record)."""
    h = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
