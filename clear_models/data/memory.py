"""What the scheduler and the scorer cross-attend to, per scene: H_LLM (``llm_features``) or the visual
``features`` — one array layout for both, (S, M, D) float16 tokens and an (S, M) mask.

H_LLM of a scene is (L layers, K tokens, D); its memory is the L·K states flattened, the token mask
repeated over layers. The visual memory is the feature token grid, every token valid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow.dataset as ds

from clear_data.errors import ConfigError, NoDataError
from clear_data.tables import Dataset
from clear_models.data.scenes import features_of
from clear_models.llm.features import read_llm_features

LLM_FEATURES = "llm_features"
MEMORIES = ("llm", "visual")  # H_LLM (llm_features) | the visual features table (the scorer of ablation row a)


@dataclass(frozen=True)
class SceneMemory:
    tokens: list[str]
    states: np.ndarray  # (S, M, D) float16
    mask: np.ndarray  # (S, M) bool
    source: str  # llm:<model hash> | visual:<encoder>

    def take(self, rows: np.ndarray) -> "SceneMemory":
        return SceneMemory([self.tokens[i] for i in rows], self.states[rows], self.mask[rows], self.source)


def llm_memory(dataset: Dataset, tokens: list[str]) -> SceneMemory:
    """H_LLM of ``tokens`` (in that order) from the ``llm_features`` table; one model hash required."""
    if not dataset.has_table(LLM_FEATURES):
        raise NoDataError(f"{dataset.root}: no llm_features table; run `clear-data llm-features` first")
    table = dataset.scan(LLM_FEATURES).to_table(filter=ds.field("scene_token").isin(tokens))
    models = sorted(set(table.column("model_hash").to_pylist()))
    if len(models) != 1:
        raise NoDataError(f"{dataset.root}: llm_features of {len(models)} models {models[:3]}; keep one (rerun "
                          "`clear-data llm-features`)")
    found, states, mask = read_llm_features(table)  # (S, L, K, D), (S, K)
    missing = sorted(set(tokens) - set(found))
    if missing:
        raise NoDataError(f"{dataset.root}: no llm_features for {len(missing)} scenes, e.g. {missing[:3]}")
    order = {t: i for i, t in enumerate(found)}
    rows = np.array([order[t] for t in tokens], dtype=np.int64)
    _, layers, width, dim = states.shape
    return SceneMemory(list(tokens), states[rows].reshape(len(rows), layers * width, dim),  # (S, L·K, D)
                       np.tile(mask[rows], (1, layers)), f"llm:{models[0]}")


def visual_memory(dataset: Dataset, encoder: str, tokens: list[str]) -> SceneMemory:
    grid = features_of(dataset, encoder, tokens)  # (S, T, D) float16
    return SceneMemory(list(tokens), grid, np.ones(grid.shape[:2], bool), f"visual:{encoder}")


def scene_memory(dataset: Dataset, kind: str, tokens: list[str], encoder: str = "bev") -> SceneMemory:
    """kind: llm | visual."""
    if kind not in MEMORIES:
        raise ConfigError(f"memory must be one of {MEMORIES}, got {kind!r}")
    return llm_memory(dataset, tokens) if kind == "llm" else visual_memory(dataset, encoder, tokens)
