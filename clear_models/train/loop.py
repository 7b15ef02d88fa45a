"""The one training loop every network of CLEAR uses (nanoGPT's train.py, as a function).

A :class:`Task` brings the model, its batches, its loss and its held-out evaluation; the loop
brings AdamW with linear warmup and cosine decay, gradient clipping, DDP, the training log, the
curves PNG, resume checkpoints and the export. Read it top to bottom: that is the whole of
training.

Device: ``config.device`` / ``config.dtype`` (:mod:`clear_models.device`). The loop moves the model
(and, through the task's optional ``to(device)``, what the task keeps beside it, such as a frozen
encoder) and every batch; the loss and the evaluation run under bf16 autocast when chosen. On CPU
with float32 nothing is moved or autocast: the same operations as before devices existed.

Determinism: the caller seeds torch before building the task's model; every random draw inside a
loss goes through ``task.generator``, saved in each checkpoint with torch's global state, and the
batch sources resume at the exact batch — so on CPU a run stopped at any checkpoint and resumed
ends with the same weights, bit for bit, as one that never stopped.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from tqdm import tqdm

from clear_data.tables import write_json
from clear_models.device import to_device
from clear_models.train.checkpoint import TrainingState, latest_checkpoint, load_checkpoint, save_checkpoint
from clear_models.train.config import TrainConfig
from clear_models.train.distributed import Processes, gather, wrap
from clear_models.train.log import plot_curves, write_log

METRICS_FILE = "metrics.json"


class Batches(Protocol):
    def set_epoch(self, epoch: int) -> None: ...
    def __iter__(self): ...
    def __len__(self) -> int: ...
    def record(self, batch: Any) -> None: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


class Task(Protocol):
    name: str  # the model's name: vae, decoder, llm, scheduler, scorer
    model: torch.nn.Module
    generator: torch.Generator | None  # every random draw of the loss

    def batches(self, processes: Processes, batch_size: int) -> Batches: ...
    def loss(self, model: torch.nn.Module, batch: Any) -> tuple[torch.Tensor, dict[str, float]]: ...
    def evaluate(self, model: torch.nn.Module) -> dict[str, float]: ...
    def export(self, run_dir: Path) -> None: ...


@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    epochs_done: int
    finished: bool  # False when max_steps stopped it early (resume continues)
    resumed_from: int | None  # step of the checkpoint it resumed from
    seconds: float
    final_metrics: dict[str, float] = field(default_factory=dict)
    log: list[dict] = field(default_factory=list)


def learning_rate(step: int, total: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(total - config.warmup_steps, 1)
    floor = config.lr * config.min_lr_ratio
    return floor + 0.5 * (config.lr - floor) * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def _optimizer(model: torch.nn.Module, config: TrainConfig, device: torch.device) -> torch.optim.Optimizer:
    """AdamW; weight decay on matrices only (nanoGPT's split: no decay on biases, norms, embeddings of size 1-D).
    On a GPU the fused kernel (one launch for every parameter, as nanoGPT); on CPU torch's default, unchanged."""
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.dim() >= 2]
    rest = [p for p in params if p.dim() < 2]
    groups = [{"params": decay, "weight_decay": config.weight_decay}, {"params": rest, "weight_decay": 0.0}]
    fused = {"fused": True} if device.type == "cuda" else {}
    return torch.optim.AdamW(groups, lr=config.lr, betas=config.betas, **fused)


def train(task: Task, config: TrainConfig, run_dir: Path, run: str, processes: Processes = Processes(),
          progress: bool = True) -> TrainResult:
    run_dir = Path(run_dir)
    placement = config.placement.for_rank(processes.local_rank)
    device = placement.torch_device
    model = task.model.to(device)
    if hasattr(task, "to"):
        task.to(device)
    ddp = wrap(model, processes)
    optimizer = _optimizer(model, config, device)
    batches = task.batches(processes, config.batch_size)
    steps_per_epoch = len(batches)
    if steps_per_epoch == 0:
        from clear_data.errors import ConfigError

        raise ConfigError(f"train {task.name}: batch size {config.batch_size} × {processes.world_size} process(es) leaves "
                          "no full batch in an epoch; lower --batch-size or add data")
    total = config.epochs * steps_per_epoch

    step, epoch, log, resumed = 0, 0, [], None
    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is not None:
        state = load_checkpoint(checkpoint, model, optimizer, task.generator)
        step, epoch, log, resumed = state.step, state.epoch, state.log, state.step
        batches.load_state_dict(state.batches["ranks"][processes.rank])
        if hasattr(task, "load_state_dict"):
            task.load_state_dict(state.task)
    elapsed = log[-1]["seconds"] if log else 0.0
    start = time.perf_counter() - elapsed

    def row(phase: str, name: str, value: float) -> dict:
        return {"model": task.name, "run": run, "step": step, "epoch": epoch, "phase": phase, "name": name,
                "value": float(value), "seconds": time.perf_counter() - start}

    def save() -> None:
        states = gather(batches.state_dict(), processes)
        if processes.is_main:
            task_state = task.state_dict() if hasattr(task, "state_dict") else {}
            save_checkpoint(run_dir, model, optimizer, TrainingState(step, epoch, {"ranks": states}, task_state, log),
                            task.generator)
            write_log(run_dir, log)

    bar = tqdm(total=total, initial=step, desc=f"train {task.name}", unit="step", disable=not progress or not processes.is_main,
               dynamic_ncols=True)
    window: dict[str, float] = {}
    window_steps, window_start = 0, time.perf_counter()
    stopped = False
    while epoch < config.epochs and not stopped:
        batches.set_epoch(epoch)
        ddp.train()
        left = (epoch + 1) * steps_per_epoch - step  # every epoch has exactly steps_per_epoch steps, on every rank
        for batch in itertools.islice(batches, left):
            lr = learning_rate(step, total, config)
            for group in optimizer.param_groups:
                group["lr"] = lr
            with placement.autocast():
                loss, terms = task.loss(ddp, to_device(batch, device))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            batches.record(batch)
            step += 1
            bar.update(1)
            for name, value in {"loss": float(loss.detach()), **terms}.items():
                window[name] = window.get(name, 0.0) + float(value)
            window_steps += 1
            if step % config.log_every == 0 or step == total:
                rate = window_steps * config.batch_size * processes.world_size / max(time.perf_counter() - window_start, 1e-9)
                log += [row("train", k, v / window_steps) for k, v in sorted(window.items())]
                log += [row("train", "lr", lr), row("train", "samples_per_s", rate)]
                bar.set_postfix(loss=f"{window['loss'] / window_steps:.4f}")
                window, window_steps, window_start = {}, 0, time.perf_counter()
            if config.checkpoint_every and step % config.checkpoint_every == 0:
                save()
            if config.max_steps is not None and step >= config.max_steps:
                stopped = True
                break
        if stopped and step < (epoch + 1) * steps_per_epoch:
            break  # mid-epoch stop: the checkpoint below records the position inside this epoch
        epoch += 1
        if epoch % config.eval_every_epochs == 0 or epoch == config.epochs:
            ddp.eval()
            with torch.no_grad(), placement.autocast():
                log += [row("eval", k, v) for k, v in sorted(task.evaluate(model).items())]
            ddp.train()
        save()
    bar.close()
    save()
    finished = epoch >= config.epochs
    final = {r["name"]: r["value"] for r in log if r["phase"] == "eval" and r["step"] == step}
    if processes.is_main:
        if finished:
            task.export(run_dir)
            write_json(run_dir / METRICS_FILE, {"model": task.name, "run": run, "steps": step, "epochs": epoch,
                                                "heldout": final})
        plot_curves(run_dir, log, f"{task.name} / {run}")
    return TrainResult(run_dir, step, epoch, finished, resumed, time.perf_counter() - start, final, log)
