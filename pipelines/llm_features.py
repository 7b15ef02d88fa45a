"""LLM-features stage: per scene the fine-tuned LLM's hidden states over the scene prompt → table
``llm_features`` (stage ``llm_features``, one shard per log; clear_models/llm/features.py says what
is fed and kept).

Inputs of a log's shard: its ingest shard (the scenes), its ``qa`` shard (the prompts), the
checkpoint's hash (weights as loaded) and the extraction settings (layers, K, batch size, max
length, prompt view, system turn): a new checkpoint or setting redoes every shard, a rerun with
the same ones skips them, and the same inputs give the same bytes (on the same machine and torch
thread count: float rounding follows the kernels). A scene of the log without a generated QA
prompt (its QA failed) is a ``failures`` row (stage ``llm_features``), the rest lands. The model
runs in this process, batched, under ``torch.inference_mode``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError, SceneError
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, plan_inputs, run_shards
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.qa import scene_prompts
from clear_data.qa.table import STAGE as QA_STAGE
from clear_data.tables import Dataset, digest_json
from pipelines.qa import read_templates

PLAN_QUESTION = read_templates(None).questions["plan"][0]  # the default question: the planning one


@dataclass(frozen=True)
class LlmFeaturesConfig:
    dataset: Path
    checkpoint: Path  # a train llm run directory, or any local checkpoint load_base reads
    layers: tuple[int, ...] = (-1,)  # output_hidden_states indices (0 = embeddings, -1 = last layer)
    last_k: int = 8  # the last K prompt tokens
    batch_size: int = 8  # prompts per forward pass (part of the inputs: it moves float rounding)
    max_length: int = 1024  # prompt tokens kept (cut from the front)
    question: str | None = PLAN_QUESTION  # asked after every prompt (the context the LLM trained in); None: none
    progress: bool = True
    device: str = "cpu"  # where the LLM runs (clear_models.device); like the thread count, not an input
    dtype: str = "float32"  # the weights as loaded: bfloat16 halves the memory (an input: it changes the states)

    def __post_init__(self) -> None:
        from clear_models.device import Placement

        Placement(self.device, self.dtype)
        if not Path(self.checkpoint).is_dir():
            raise ConfigError(f"--checkpoint {self.checkpoint}: not a directory")
        if not self.layers:
            raise ConfigError("--layers: give at least one layer index")
        if self.last_k < 1 or self.batch_size < 1 or self.max_length < 1:
            raise ConfigError(f"--last-k, --batch-size and --max-length must be >= 1, got {self.last_k}, {self.batch_size}, "
                              f"{self.max_length}")


@dataclass(frozen=True)
class LlmFeaturesSummary:
    jobs: JobSummary
    model_hash: str
    scenes: int  # scenes encoded in this run
    failed_scenes: int
    shape: tuple[int, int, int] | None  # (L, K, D)
    compute_seconds: float

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    def render(self) -> str:
        from clear_models.llm.features import STAGE, TABLE

        lines = [self.jobs.render([TABLE, "failures"])]
        rate = f", {self.scenes / self.compute_seconds:.1f} scenes/s" if self.scenes and self.compute_seconds > 0 else ""
        shape = f" of (L, K, D) = {self.shape}" if self.shape else ""
        lines.append(f"llm_features: {self.scenes} scenes encoded{shape}{rate}; model {self.model_hash[:16]}")
        if self.failed_scenes:
            lines.append(f"  {self.failed_scenes} scenes failed (table failures, stage {STAGE.name})")
        return "\n".join(lines)


def llm_features_log(shard: str, root: Path, split: str, config: LlmFeaturesConfig, reader, prompts: dict[str, str],
                     inputs: dict, progress) -> ShardResult:
    from clear_models.llm.features import STAGE, TABLE, llm_features_table
    from clear_models.llm.hidden import HiddenStates, extract_hidden

    dataset = Dataset(root)
    start = time.perf_counter()
    scenes = dataset.read_shard("scenes", shard, {"split": split}, columns=["scene_token"]).column("scene_token").to_pylist()
    tokens = [t for t in scenes if t in prompts]
    failures = [SceneFailure(t, SceneError(t, f"no generated qa prompt; rerun `{QA_STAGE.command}`"))
                for t in scenes if t not in prompts]
    texts = [reader.text(prompts[t], config.question) for t in tokens]
    dim = reader.model.config.hidden_size
    if texts:
        hidden = extract_hidden(reader.model, reader.tokenizer, texts, config.layers, config.last_k, config.batch_size,
                                config.max_length)
    else:
        hidden = HiddenStates(np.zeros((0, len(config.layers), config.last_k, dim), np.float16),
                              np.zeros((0, config.last_k), bool), np.zeros(0, np.int64), config.layers, config.last_k)
    progress(len(scenes))
    writer = dataset.begin(STAGE.name, shard)
    writer.write(TABLE, llm_features_table(tokens, shard, texts, hidden, reader.hash), {"split": split})
    writer.write("failures", failures_table(shard, failures), {"stage": STAGE.name})
    shape = [int(v) for v in hidden.states.shape[1:]]
    writer.commit(inputs, {"scenes": len(tokens), "failed": len(failures), "shape": shape, "model_hash": reader.hash})
    return ShardResult(shard, "done", rows={TABLE: len(tokens), "failures": len(failures)},
                       extra={"scenes": len(tokens), "failed": len(failures), "shape": shape,
                              "compute_seconds": time.perf_counter() - start})


def _dispatch(shard, root, logs, config, reader, prompts, inputs, progress):
    return llm_features_log(shard, root, logs[shard][0], config, reader, prompts, inputs[shard], progress)


def run(config: LlmFeaturesConfig) -> LlmFeaturesSummary:
    from clear_models.llm.features import STAGE, load_reader

    dataset = Dataset(config.dataset)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    prompts = scene_prompts(dataset)  # refuses a missing qa table or another prompt layout
    reader = load_reader(config.checkpoint, config.device, config.dtype)
    settings = {**reader.settings(), "layers": list(config.layers), "last_k": config.last_k,
                "batch_size": config.batch_size, "max_length": config.max_length, "question": config.question}
    if config.dtype != "float32":  # float32 shards made before dtypes existed stay current
        settings["dtype"] = config.dtype
    shards = sorted(logs)
    inputs, blocked = plan_inputs(shards, lambda s: {**dataset.upstream(INGEST.name, s, INGEST.command),
                                                     **dataset.upstream(QA_STAGE.name, s, QA_STAGE.command),
                                                     "checkpoint": reader.hash, "config": digest_json(settings),
                                                     "code": __version__})
    weights = {s: dataset.marker(INGEST.name, s).extra.get("scenes", 1) for s in shards}
    jobs = run_shards(STAGE.name, _dispatch, shards, dataset.root, logs, config, reader, prompts, inputs,
                      workers=1, unit="scene", weights=weights, blocked=blocked, progress=config.progress,
                      complete=lambda s: dataset.is_current(STAGE.name, s, inputs[s]))
    dataset.update_manifest(STAGE.name, {**settings, "checkpoint": str(config.checkpoint),
                                         "failed": {r.shard: r.error for r in jobs.failed}})
    done = jobs.done
    shape = next((tuple(r.extra["shape"]) for r in done if r.extra.get("scenes")), None)
    return LlmFeaturesSummary(jobs, reader.hash, sum(r.extra.get("scenes", 0) for r in done),
                              sum(r.extra.get("failed", 0) for r in done), shape,
                              sum(r.extra.get("compute_seconds", 0.0) for r in done))
