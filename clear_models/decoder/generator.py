"""``clear-decoder``: the trained CLEAR decoder as a pool generator.

It reads a :class:`~clear_data.pools.inputs.PlannerScene` — the scene's feature tokens, ego state and
command — and nothing else: no expert future, no positives. ``seed`` fixes the N noise vectors, so
a scheme's candidates are reproducible; the candidate rows record the sha256 of the weights
(``checkpoint``), the seed, and in ``latent`` the PCA coefficients (as ``drift-pca``). F_traj, the
features the scorer reads, is 4× wider than a pool's poses; it is not stored but regenerated from
(scene, α, N, seed) by :meth:`ClearDecoderGenerator.decode` — bit for bit the same forward pass.

Parameters (``[generators.clear-decoder]`` of the pools config, or ``clear-data pools --checkpoint``):
``checkpoint`` — a decoder run directory (default ``DATASET/models/decoder/default``); ``device`` —
where it runs (cpu | cuda | cuda:N, ``clear-data pools --device``; not part of what a pool is: the
noise is drawn on CPU either way, so a GPU pool differs from a CPU one by float rounding only).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from clear_data.errors import ConfigError
from clear_data.features.table import features_stage
from clear_data.pools.drift_pca import basis_fingerprint
from clear_data.pools.generator import Generated, GeneratorSpec, check_request
from clear_data.pools.inputs import PlannerScene, read_planner_scenes
from clear_data.splits import read_splits
from clear_data.tables import Dataset
from clear_data.trajectory.tables import PCA, PCA_SHARD, load_basis
from clear_models.data.batch import PlannerInputs
from clear_models.decoder.config import DecoderConfig
from clear_models.decoder.model import ClearDecoder, DecoderOutput
from clear_models.device import check_device, to_device
from clear_models.train.checkpoint import load_exported, model_hash, read_exported, run_directory
from clear_models.train.provenance import check_split

NAME = "clear-decoder"


def load_decoder(run_dir: Path, dataset: Dataset) -> tuple[ClearDecoder, dict]:
    """The exported decoder of a run (eval mode, frozen) and its config; the dataset's PCA basis must be the
    one it was trained with."""
    meta = read_exported(run_dir)
    basis = load_basis(dataset)
    if meta["pca_basis"] != basis_fingerprint(basis):
        raise ConfigError(f"{run_dir}: the decoder was trained with PCA basis {meta['pca_basis']}, {dataset.root} has "
                          f"{basis_fingerprint(basis)}; retrain it (`clear-data train decoder`) after `clear-data pca`")
    f = meta["features"]
    model = ClearDecoder(DecoderConfig(**meta["config"]), f["tokens"], f["dim"], basis)
    return load_exported(model, run_dir).eval().requires_grad_(False), meta


@dataclass
class ClearDecoderGenerator:
    model: ClearDecoder
    encoder: str  # the features table's encoder it reads
    checkpoint: str  # sha256 of the weights
    run_dir: str
    trained_logs: frozenset[str] = frozenset()  # the logs it trained on: the pool job never pools them
    device: str = "cpu"
    name: str = NAME

    def describe(self) -> dict[str, Any]:
        return {"generator": self.name, "checkpoint": self.checkpoint, "run": self.run_dir, "encoder": self.encoder}

    def decode(self, scene: PlannerScene, alpha: float, n: int, seed: int) -> DecoderOutput:
        """The decoder's full output for one scene and scheme (poses, coefficients, F_traj), batch of one."""
        check_request(alpha, n)
        g = torch.Generator().manual_seed(int(seed))
        noise = torch.randn(1, n, self.model.config.noise_dim, generator=g)  # (1, n, noise_dim)
        device = torch.device(self.device)
        with torch.no_grad():
            return self.model(to_device(PlannerInputs.of([scene]), device), torch.tensor([float(alpha)]).to(device),
                              noise.to(device))

    def generate(self, scene: PlannerScene, alpha: float, n: int, seed: int) -> Generated:
        """The pool job's call: one thread (its workers parallelise over logs), the caller's setting restored."""
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            out = self.decode(scene, alpha, n, seed)
        finally:
            torch.set_num_threads(threads)
        poses = out.poses[0].double().cpu().numpy()  # (n, 8, 3)
        return Generated(poses, np.full(n, -1, np.int64), out.coefficients[0].double().cpu().numpy())


def _run_dir(dataset: Dataset, params: Mapping[str, Any]) -> Path:
    unknown = sorted(set(params) - {"checkpoint", "device"})
    if unknown:
        raise ConfigError(f"{NAME}: unknown parameters {unknown}; known ['checkpoint', 'device']")
    return run_directory(dataset.root, "decoder", params.get("checkpoint") or "default")


def _build(dataset: Dataset, params: Mapping[str, Any]) -> ClearDecoderGenerator:
    """The exported decoder of the run, refused when it was trained under another split than the dataset's."""
    run_dir = _run_dir(dataset, params)
    device = str(check_device(params.get("device") or "cpu"))
    model, meta = load_decoder(run_dir, dataset)
    data = check_split(run_dir, read_splits(dataset))
    return ClearDecoderGenerator(model.to(device), meta["features"]["encoder"], model_hash(model), str(run_dir),
                                 frozenset(data["logs"]), device)


def _read_scenes(dataset: Dataset, split: str, log: str, generator: ClearDecoderGenerator) -> dict[str, PlannerScene]:
    return read_planner_scenes(dataset, split, log, generator.encoder)


def _upstream(dataset: Dataset, log: str, generator: ClearDecoderGenerator) -> dict[str, str]:
    stage = features_stage(generator.encoder)
    return {**dataset.upstream(stage.name, log, stage.command), **dataset.upstream(PCA.name, PCA_SHARD, PCA.command)}


SPEC = GeneratorSpec(NAME, _build, _read_scenes, _upstream)
