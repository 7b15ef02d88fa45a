"""The ``llm_features`` table: per scene the fine-tuned LLM's hidden states H_LLM over the scene prompt.

What the model reads per scene is the scene description the QA questions are asked after
(``qa.prompt``, :func:`clear_data.qa.scene_prompts`) seen through the checkpoint's prompt view,
followed by one fixed question, wrapped as the model was trained —
``chat_prefix(view(prompt), question, system)`` — so the states are read in a context the LLM
trained on (every training sequence had a question; by default the planning question, whose answer
is the trajectory the scorer ranks) and its last tokens are ``<|im_end|>``,
``<|im_start|>assistant`` and a newline: the same in every scene, placed where the model starts
an answer and attending to all of the prompt. ``question=None`` reads the bare prompt. Of those the table keeps the chosen layers at the
last K tokens, (L, K, D) float16, with a (K,) mask (:mod:`~clear_models.llm.hidden`).

A checkpoint directory is anything :func:`~clear_models.llm.model.load_base` reads; a
``clear-data train llm`` run directory also holds ``llm.json`` (prompt view, system turn),
without it the prompt is fed whole with the system turn (an untuned chat model's layout).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.jobs.stage import Stage
from clear_data.qa import PROMPT_VERSION
from clear_data.qa.prompt import PromptView, view_prompt
from clear_data.tables.codecs import nested
from clear_models.llm.hidden import HiddenStates
from clear_models.llm.task import LLM_FILE
from clear_models.llm.tokenizer import SYSTEM, chat_prefix

TABLE = "llm_features"
STAGE = Stage("llm_features", (TABLE, "failures"), "clear-data llm-features --checkpoint DIR")


@dataclass(frozen=True, eq=False)
class SceneReader:
    """A loaded checkpoint and how it reads a scene."""

    model: object
    tokenizer: object
    hash: str  # model_hash of the weights as loaded
    view: PromptView = field(default_factory=PromptView)
    system: bool = True
    no_think: bool = False  # the run was trained after Qwen 3.5's empty think block (a --base run)

    def text(self, prompt: str, question: str | None = None) -> str:
        return chat_prefix(view_prompt(prompt, self.view), question, SYSTEM if self.system else None, self.no_think)

    def settings(self) -> dict:
        out = {"model_hash": self.hash, "view": asdict(self.view), "system": self.system}
        return {**out, "no_think": True} if self.no_think else out  # earlier shards stay current


def load_reader(directory: Path, device: str = "cpu", dtype: str = "float32") -> SceneReader:
    """The checkpoint in ``directory`` (its weights hashed as loaded, in ``dtype``) on ``device``, and its
    reading settings."""
    from clear_models.device import DTYPES, check_device
    from clear_models.llm.model import load_base, model_hash

    model, tokenizer = load_base(Path(directory), DTYPES[dtype], flag="--checkpoint")
    model = model.to(check_device(device)).eval()
    path = Path(directory) / LLM_FILE
    if not path.is_file():
        return SceneReader(model, tokenizer, model_hash(model))
    config = json.loads(path.read_text())["config"]
    return SceneReader(model, tokenizer, model_hash(model), PromptView(**config["view"]), bool(config["system"]),
                       bool(config.get("no_think", False)))


def llm_features_table(tokens: list[str], log_name: str, texts: list[str], hidden: HiddenStates, model_hash: str) -> pa.Table:
    """One shard's rows (without the split partition column), in the order given."""
    n, layers, k, d = hidden.states.shape
    return pa.table({
        "scene_token": pa.array(tokens, pa.string()),
        "log_name": pa.array([log_name] * n, pa.string()),
        "model_hash": pa.array([model_hash] * n, pa.string()),
        "prompt": pa.array(texts, pa.string()),
        "prompt_version": pa.array(np.full(n, PROMPT_VERSION, np.int64)),
        "prompt_tokens": pa.array(hidden.lengths.astype(np.int64)),
        "layers": pa.array([list(hidden.layers)] * n, pa.list_(pa.int64())),
        "num_layers": pa.array(np.full(n, layers, np.int64)),
        "num_tokens": pa.array(np.full(n, k, np.int64)),
        "hidden_dim": pa.array(np.full(n, d, np.int64)),
        "states": nested(hidden.states.reshape(n, layers, k, d), pa.float16()),
        "mask": nested(hidden.mask.reshape(n, k), pa.bool_()),
    })


def read_llm_features(table: pa.Table) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Rows of the table → scene tokens, states (N, L, K, D) float16, mask (N, K) bool."""
    if not table.num_rows:
        return [], np.zeros((0, 0, 0, 0), np.float16), np.zeros((0, 0), bool)
    layers, k, d = (table[c][0].as_py() for c in ("num_layers", "num_tokens", "hidden_dim"))
    states = table.column("states").combine_chunks().flatten().flatten().flatten().to_numpy(zero_copy_only=False)
    mask = table.column("mask").combine_chunks().flatten().to_numpy(zero_copy_only=False)
    n = table.num_rows
    return table.column("scene_token").to_pylist(), states.reshape(n, layers, k, d), mask.reshape(n, k).astype(bool)
