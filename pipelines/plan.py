"""``clear-data plan``: the CLEAR planner over a dataset's scenes → a submission + what it chose + latency.

Per scene: features and H_LLM (from their tables) → scheduler (α, N) → decoder → scorer → one
trajectory. ``--alpha/--n`` replace the scheduler by a fixed scheme and ``--scorer`` picks the
scorer run (one trained on the visual features gives ablation row (a)), so every row of the
paper's ablation is a run of this command. Writes, atomically and validated:

* ``--out FILE`` — the submission (schema ``submission``: scene_token, poses), read by ``clear-data evaluate``;
* ``FILE`` with suffix ``.plan.parquet`` — scheme, chosen candidate and score per scene (schema ``plan``);
* ``FILE`` with suffix ``.latency.parquet`` — seconds per stage (schema ``plan_latency``);
* ``FILE`` with suffix ``.run.json`` — what it planned and with what: the role and logs planned, the
  splits fingerprint, the sha256 of every model's weights, and the planned logs any model trained on.

By default it plans the test logs only (``--role test``). Before planning it refuses, in one line, a
chain that does not belong together (``clear_models.train.provenance``): a decoder, scorer or
scheduler trained under another split, or a scorer / scheduler trained on another decoder's pools.
The decoder's noise for (scene, α, N) is the pool job's (``clear_data.pools.schemes.scheme_seed``,
generator ``clear-decoder``, the same base seed), so the planner ranks exactly the candidates the
``clear-decoder`` pools of that scheme hold — which is what lets the report bound each row by the
best candidate of the pools it chose from.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
from tqdm import tqdm

from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import log_shards
from clear_data.pools.inputs import read_planner_scenes
from clear_data.splits import Splits, read_splits
from clear_data.tables import Dataset, load_schema, write_json, write_parquet
from clear_data.tables.codecs import nested
from clear_models.data.memory import SceneMemory, scene_memory, source_parts
from clear_models.decoder.generator import SPEC as DECODER
from clear_models.device import Placement
from clear_models.planner import STAGES, ClearPlanner, Plan
from clear_models.scheduler.config import SchedulerConfig
from clear_models.scheduler.model import AdaptiveScheduler
from clear_models.scorer.config import ScorerConfig
from clear_models.scorer.model import CrossAttentionScorer
from clear_models.train.checkpoint import load_exported, read_exported, run_directory, weights_sha256
from clear_models.train.provenance import check_split, check_upstream, read_run


@dataclass(frozen=True)
class PlanConfig:
    dataset: Path
    out: Path
    split: str | None = None  # only this NAVSIM split's scenes
    role: str | None = "test"  # only the logs of this role (clear_data.splits); None = every log
    decoder: str = "default"  # run names under DATASET/models/<model>/, or run directories
    scheduler: str = "default"
    scorer: str = "default"
    alpha: float | None = None  # fixed scheme (both or neither): no scheduler
    n: int | None = None
    seed: int = 0
    batch_size: int = 64
    device: str = "cpu"  # where the three networks run (clear_models.device)
    dtype: str = "float32"  # or bfloat16 autocast
    progress: bool = True

    def __post_init__(self) -> None:
        Placement(self.device, self.dtype)
        if (self.alpha is None) != (self.n is None):
            raise ConfigError("plan: give both --alpha and --n (a fixed scheme) or neither (the scheduler chooses)")
        if self.alpha is not None and (not 0 <= self.alpha <= 1 or self.n < 1):
            raise ConfigError(f"plan: need 0 <= --alpha <= 1 and --n >= 1, got {self.alpha}, {self.n}")


@dataclass(frozen=True)
class PlanSummary:
    out: Path
    scenes: int
    latency: dict[str, float]  # ms per scene by stage
    mean_n: float
    scorer_memory: str
    scheduler: str
    in_sample_logs: list[str]  # planned logs some model trained on (only under a split whose roles share logs)

    def render(self) -> str:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in self.latency.items())
        warning = (f"\n  {len(self.in_sample_logs)} planned logs trained a model (roles share logs): in-sample"
                   if self.in_sample_logs else "")
        return (f"plan: {self.scenes} scenes → {self.out} (scheduler {self.scheduler}, scorer reads {self.scorer_memory}, "
                f"mean N {self.mean_n:.1f})\n  ms per scene: {stages}{warning}")


def _scheduler(folder: Path) -> tuple[AdaptiveScheduler, dict]:
    meta = read_exported(folder)
    model = AdaptiveScheduler(SchedulerConfig(**meta["config"]), meta["memory_dim"], len(meta["schemes"]["n"]))
    return load_exported(model, folder).eval(), meta


def _scorer(folder: Path) -> tuple[CrossAttentionScorer, dict]:
    meta = read_exported(folder)
    model = CrossAttentionScorer(ScorerConfig(**meta["config"]), meta["candidate_dim"], meta["memory_dim"])
    return load_exported(model, folder).eval(), meta


def _memory(dataset: Dataset, source: str, tokens: list[str]) -> SceneMemory:
    """The memory a network was trained on (its export's ``memory``: llm:<hash> | visual:<encoder> | both:…)."""
    kind, encoder, _ = source_parts(source)
    memory = scene_memory(dataset, kind, tokens, encoder or "bev")
    if memory.source != source:
        raise ConfigError(f"{dataset.root}: a network was trained on {source} but the dataset has {memory.source}; "
                          "rerun `clear-data llm-features` with its LLM or retrain it")
    return memory


def select_tokens(dataset: Dataset, split: str | None, logs: list[str] | None) -> dict[str, list[str]]:
    """log → its scene tokens to plan (sorted): the NAVSIM ``split`` (None = all) of ``logs`` (None = all)."""
    table = dataset.read("scenes", columns=["scene_token", "log_name", "split"])
    keep = None if logs is None else set(logs)
    out: dict[str, list[str]] = {}
    for token, log, s in zip(*(table.column(c).to_pylist() for c in ("scene_token", "log_name", "split"))):
        if (split is None or s == split) and (keep is None or log in keep):
            out.setdefault(log, []).append(token)
    if not out:
        raise NoDataError(f"{dataset.root}: no scenes to plan (split {split}, {len(keep) if keep is not None else 'all'} logs)")
    return {log: sorted(t) for log, t in sorted(out.items())}


@dataclass(frozen=True)
class Chain:
    """The runs a plan combines, checked against each other and the splits table."""

    decoder: Path
    scorer: Path
    scheduler: Path | None

    def check(self, splits: Splits) -> dict:
        """Refuse a run trained under another split, or a scorer / scheduler trained on another decoder; → upstream
        (model → sha256 of its weights) and the logs each model trained on."""
        upstream, trained = {"decoder": weights_sha256(self.decoder)}, {}
        for name, run_dir in (("decoder", self.decoder), ("scorer", self.scorer), ("scheduler", self.scheduler)):
            if run_dir is None:
                continue
            trained[name] = check_split(run_dir, splits)["logs"]
            upstream[name] = weights_sha256(run_dir)
            if name != "decoder":
                check_upstream(run_dir, "decoder", self.decoder, upstream["decoder"])
                upstream.update({k: v for k, v in read_run(run_dir)["upstream"].items() if k == "llm"})
        upstream.update(read_run(self.decoder)["upstream"])  # the VAE it was trained with
        return {"upstream": dict(sorted(upstream.items())), "trained_logs": trained}


def run(config: PlanConfig) -> PlanSummary:
    dataset = Dataset(config.dataset)
    start_all = time.perf_counter()
    splits = read_splits(dataset)
    chain = Chain(run_directory(dataset.root, "decoder", config.decoder), run_directory(dataset.root, "scorer", config.scorer),
                  run_directory(dataset.root, "scheduler", config.scheduler) if config.alpha is None else None)
    checked = chain.check(splits)
    placement = Placement(config.device, config.dtype)
    decoder = DECODER.build(dataset, {"checkpoint": str(chain.decoder), "device": config.device})
    scorer, scorer_meta = _scorer(chain.scorer)
    scorer = scorer.to(placement.torch_device)
    if chain.scheduler is not None:
        scheduler, meta = _scheduler(chain.scheduler)
        schemes = list(zip(meta["schemes"]["alpha"], meta["schemes"]["n"]))
        planner = ClearPlanner(decoder, scorer, scheduler.to(placement.torch_device), schemes, seed=config.seed,
                               placement=placement)
        scheduler_source, scheduler_name = meta["memory"], str(chain.scheduler)
    else:
        planner = ClearPlanner(decoder, scorer, None, fixed=(config.alpha, config.n), seed=config.seed,
                               placement=placement)
        scheduler_source, scheduler_name = None, f"fixed α = {config.alpha}, N = {config.n}"
    logs = select_tokens(dataset, config.split, splits.require(dataset.root, config.role) if config.role else None)
    navsim_splits = {log: s for log, (s, _) in log_shards(dataset).items()}
    plans: list[Plan] = []
    start = time.perf_counter()
    everything = [t for tokens in logs.values() for t in tokens]  # one scan of each memory table, not one per log
    scorer_memory = _memory(dataset, scorer_meta["memory"], everything)
    scheduler_memory = _memory(dataset, scheduler_source, everything) if scheduler_source else None
    read_seconds = time.perf_counter() - start
    bar = tqdm(total=len(everything), desc="plan", unit="scene", disable=not config.progress)
    offset = 0
    for log, tokens in logs.items():
        start = time.perf_counter()
        scenes_of_log = read_planner_scenes(dataset, navsim_splits[log], log, decoder.encoder)
        scenes = [scenes_of_log[t] for t in tokens]
        read_seconds += time.perf_counter() - start
        for i in range(0, len(scenes), config.batch_size):
            rows = np.arange(offset + i, offset + min(i + config.batch_size, len(scenes)))
            plans += planner.plan(scenes[i:i + config.batch_size],
                                  scheduler_memory.take(rows) if scheduler_memory else None, scorer_memory.take(rows))
            bar.update(len(rows))
        offset += len(tokens)
    bar.close()
    total = time.perf_counter() - start_all
    seconds = {"read_inputs": read_seconds, **planner.seconds, "total": total}
    in_sample = sorted({log for trained in checked["trained_logs"].values() for log in trained} & set(logs))
    record = {"role": config.role, "splits": splits.fingerprint, "shared": splits.shared, "logs": sorted(logs),
              "scenes": len(plans), "upstream": checked["upstream"], "in_sample_logs": in_sample,
              "runs": {k: str(v) for k, v in vars(chain).items() if v is not None}, "placement": placement.record()}
    write_outputs(config.out, plans, seconds, config.batch_size, record, placement.record()["name"])
    return PlanSummary(Path(config.out), len(plans), {k: 1000 * v / len(plans) for k, v in seconds.items()},
                       float(np.mean([p.n for p in plans])), scorer_meta["memory"], scheduler_name, in_sample)


def write_outputs(out: Path, plans: list[Plan], seconds: dict[str, float], batch_size: int, record: dict,
                  device: str = "cpu") -> None:
    """``device``: what ran the networks, as the latency table records it ("cpu" or the GPU's name)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(record_path(out), record)
    tokens = pa.array([p.scene_token for p in plans], pa.string())
    submission = pa.table({"scene_token": tokens, "poses": nested(np.stack([p.poses for p in plans]), pa.float64())})
    plan = pa.table({"scene_token": tokens, "alpha": pa.array([p.alpha for p in plans], pa.float64()),
                     "n": pa.array([p.n for p in plans], pa.int64()),
                     "scheme_id": pa.array([p.scheme_id for p in plans], pa.int64()),
                     "chosen": pa.array([p.chosen for p in plans], pa.int64()),
                     "score": pa.array([p.score for p in plans], pa.float64())})
    stages = ["read_inputs", *STAGES, "total"]
    latency = pa.table({"stage": pa.array(stages), "scenes": pa.array([len(plans)] * len(stages), pa.int64()),
                        "seconds": pa.array([seconds[s] for s in stages], pa.float64()),
                        "ms_per_scene": pa.array([1000 * seconds[s] / len(plans) for s in stages], pa.float64()),
                        "batch_size": pa.array([batch_size] * len(stages), pa.int64()),
                        "threads": pa.array([torch.get_num_threads()] * len(stages), pa.int64()),
                        "device": pa.array([device] * len(stages))})
    for name, table, path in (("plan", plan, sidecar(out, "plan")), ("plan_latency", latency, sidecar(out, "latency")),
                              ("submission", submission, out)):  # the submission last: its presence means complete
        write_parquet(load_schema(name).conform(table, str(path)), path)


def sidecar(out: Path, kind: str) -> Path:
    return Path(out).with_suffix(f".{kind}.parquet")


def record_path(out: Path) -> Path:
    """``FILE.run.json``: what a plan planned and with which runs."""
    return Path(out).with_suffix(".run.json")
