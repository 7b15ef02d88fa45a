"""What the scheduler and the scorer train on: the decoder-made pools of the contrastive logs (validation logs for
their figures) and a memory — H_LLM of a named LLM run, the visual features, or both.

Both networks learn from pools the decoder made on logs it never trained on, so the decoder must have
been trained under the same ``splits`` table; their ``run.json`` records the sha256 of the decoder's
weights (whose pools and F_traj they learn) and of the LLM's (whose H_LLM they read), which
``plan`` checks before it combines them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.dataset as ds

from clear_data.errors import ConfigError, NoDataError
from clear_data.splits import read_splits, scene_logs
from clear_data.tables import Dataset
from clear_models.data.memory import SceneMemory, scene_memory, source_parts
from clear_models.train.checkpoint import run_directory, weights_sha256
from clear_models.train.provenance import check_split

ROLE = "contrastive"
LLM_FILE = "llm.json"


def decoder_dir(job, dataset: Dataset) -> Path:
    return run_directory(dataset.root, "decoder", job.settings.get("data", {}).get("decoder", "default"))


def llm_dir(job, dataset: Dataset) -> Path:
    return run_directory(dataset.root, "llm", job.settings.get("data", {}).get("llm", "default"))


def run_inputs(job, dataset: Dataset) -> dict:
    roles = read_splits(dataset)
    roles.require(dataset.root, ROLE, "validation")
    decoder = decoder_dir(job, dataset)
    check_split(decoder, roles)
    upstream = {"decoder": weights_sha256(decoder)}
    if job.settings.get("data", {}).get("memory", "llm") in ("llm", "both"):
        llm = llm_dir(job, dataset)
        check_split(llm, roles)
        upstream["llm"] = weights_sha256(llm)
    return {"data": roles.data(ROLE), "upstream": upstream}


def split_tokens(dataset: Dataset, tokens: list[str], logs: dict) -> tuple[list[str], list[str]]:
    """(contrastive-log tokens, validation-log tokens) of ``tokens``, sorted."""
    log_of = scene_logs(dataset, tokens)
    train, held = set(logs["logs"]), set(logs["validation_logs"])
    return sorted(t for t in tokens if log_of[t] in train), sorted(t for t in tokens if log_of[t] in held)


def pooled_tokens(dataset: Dataset, generator: str, logs: dict) -> tuple[list[str], list[str]]:
    """Scenes of the training and validation logs that have ``generator`` labels; a named error when a side is empty."""
    if not dataset.has_table("labels"):
        raise NoDataError(f"{dataset.root}: no labels; run `clear-data pools --generator {generator}` first")
    wanted = list(logs["logs"]) + list(logs["validation_logs"])
    table = dataset.read("labels", columns=["scene_token", "log_name"],
                         filter=(ds.field("generator") == generator) & ds.field("log_name").isin(wanted))
    train, held = split_tokens(dataset, table.column("scene_token").to_pylist(), logs)
    if not train or not held:
        raise NoDataError(f"{dataset.root}: {generator} pools on {len(train)} scenes of the contrastive logs and "
                          f"{len(held)} of the validation logs; need both (run `clear-data pools --generator {generator}`)")
    return train, held


def memory_of(job, dataset: Dataset, tokens: list[str]) -> SceneMemory:
    """The job's memory over ``tokens``; for H_LLM, refused unless the table holds the named LLM run's states."""
    data = job.settings.get("data", {})
    memory = scene_memory(dataset, data.get("memory", "llm"), tokens, data.get("encoder", "bev"))
    _, _, llm = source_parts(memory.source)
    if llm is not None:
        path = llm_dir(job, dataset) / LLM_FILE
        expected = json.loads(path.read_text())["hash"] if path.is_file() else None
        if llm != f"llm:{expected}":
            raise ConfigError(f"{dataset.root}: llm_features hold {llm}, not the LLM of {path.parent} "
                              f"({expected}); rerun `clear-data llm-features --checkpoint {path.parent}`")
    return memory
