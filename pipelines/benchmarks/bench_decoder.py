"""CLEAR decoder throughput on CPU: scenes/s and candidates/s for N = 16, 64, 256, and time per training step.

    python -m pipelines.benchmarks.bench_decoder [--run DIR --dataset D] [--preset small] [--batch 64] [--threads 2]

With ``--run`` and ``--dataset`` the exported decoder of that run is timed on that dataset's feature
shape; otherwise a randomly initialised decoder of ``--preset`` on the bev feature shape (64 × 576)
and a synthetic PCA basis (the cost does not depend on the weights). Generation runs in batches of
``--batch`` scenes, each with N candidates, under ``torch.inference_mode``; the training step is one
forward + backward of the decoder through a VAE encoder of the small preset (the drift + WTA loss),
at the training config's batch size. The load average is printed beside the figures: the machine
is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from clear_data.pools.inputs import EGO_DIM
from clear_models.data.batch import DriftTargets, PlannerInputs, SceneBatch
from clear_models.decoder.config import DriftConfig, preset
from clear_models.decoder.model import ClearDecoder


def _basis():
    from clear_data.trajectory.pca import fit_pca

    rng = np.random.default_rng(0)
    t = np.arange(1, 9) * 0.5
    speed, curve = rng.uniform(2, 12, 500), rng.uniform(-0.05, 0.05, 500)
    poses = np.stack([speed[:, None] * t, 0.5 * curve[:, None] * (speed[:, None] * t) ** 2,
                      curve[:, None] * speed[:, None] * t], -1)
    return fit_pca(poses, n_components=12)


def _inputs(b: int, tokens: int, dim: int) -> PlannerInputs:
    g = torch.Generator().manual_seed(0)
    command = torch.zeros(b, 4)
    command[:, 1] = 1
    return PlannerInputs(torch.randn(b, tokens, dim, generator=g), torch.randn(b, EGO_DIM, generator=g), command)


def generation(model: ClearDecoder, tokens: int, dim: int, batch: int, n: int, repeats: int) -> float:
    """Seconds per batch of ``batch`` scenes × ``n`` candidates (median of ``repeats``)."""
    inputs = _inputs(batch, tokens, dim)
    alpha = torch.full((batch,), 0.5)
    noise = torch.randn(batch, n, model.config.noise_dim)
    times = []
    with torch.inference_mode():
        model(inputs, alpha, noise)  # warm-up
        for _ in range(repeats):
            start = time.perf_counter()
            model(inputs, alpha, noise)
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def training_step(model: ClearDecoder, tokens: int, dim: int, batch: int, repeats: int) -> float:
    from clear_models.decoder.task import DecoderTask
    from clear_models.vae.config import preset as vae_preset
    from clear_models.vae.model import TrajectoryEncoder

    task = DecoderTask.__new__(DecoderTask)  # the loss only: no dataset needed
    task.vae = TrajectoryEncoder(vae_preset("small")).requires_grad_(False)
    task.config, task.drift, task.generator = model.config, DriftConfig(), torch.Generator().manual_seed(0)
    positives = torch.randn(batch, 32, 8, 3)
    targets = DriftTargets(torch.randn(batch, 8, 3), positives, torch.ones(batch, 32, dtype=torch.bool))
    scenes = SceneBatch([str(i) for i in range(batch)], _inputs(batch, tokens, dim), targets)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        loss, _ = task.loss(model, scenes)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a decoder run directory (with --dataset)")
    parser.add_argument("--dataset", type=Path, default=None)
    parser.add_argument("--preset", default="small")
    parser.add_argument("--batch", type=int, default=64, help="scenes per forward pass")
    parser.add_argument("--train-batch", type=int, default=32, help="scenes per training step (N = 16)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.run is not None:
        from clear_data.tables import Dataset
        from clear_models.decoder.generator import load_decoder

        model, meta = load_decoder(args.run, Dataset(args.dataset))
        tokens, dim = meta["features"]["tokens"], meta["features"]["dim"]
    else:
        tokens, dim = 64, 576
        model = ClearDecoder(preset(args.preset), tokens, dim, _basis()).eval()
    load0 = os.getloadavg()[0]
    rows = []
    for n in (16, 64, 256):
        seconds = generation(model, tokens, dim, args.batch, n, args.repeats)
        rows.append({"n": n, "scenes_per_s": args.batch / seconds, "candidates_per_s": args.batch * n / seconds})
    step = training_step(model.train().requires_grad_(True), tokens, dim, args.train_batch, args.repeats)
    out = {"preset": model.config.__dict__, "threads": args.threads, "batch": args.batch, "generation": rows,
           "train_step_s": step, "train_batch": args.train_batch,
           "load_avg": [round(load0, 2), round(os.getloadavg()[0], 2)]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"CLEAR decoder ({'run ' + str(args.run) if args.run else 'preset ' + args.preset}), {args.threads} threads, "
          f"batches of {args.batch} scenes, features {tokens} × {dim}")
    for r in rows:
        print(f"  N = {r['n']:>3}: {r['scenes_per_s']:8.1f} scenes/s  {r['candidates_per_s']:10.0f} candidates/s")
    print(f"  training step (B = {args.train_batch}, N = 16, drift + WTA, backward, AdamW): {step * 1000:.0f} ms")
    print(f"  load average {out['load_avg'][0]} → {out['load_avg'][1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
