"""What the scheduler and the scorer cross-attend to, per scene: H_LLM (``llm_features``), the visual
``features``, or both — one array layout for all, (S, M, D) float16 tokens and an (S, M) mask.

H_LLM of a scene is (L layers, K tokens, D); its memory is the L·K states flattened, the token mask
repeated over layers. The visual memory is the feature token grid, every token valid. ``both`` is
the paper's LLM scorer with its vision kept: the two token sets side by side, each zero-padded to
the wider width plus a one-hot source column (the memory projection learns a source embedding from
it), so H_LLM adds to vision instead of replacing it.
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
MEMORIES = ("llm", "visual", "both")  # H_LLM (llm_features) | the visual features (ablation row a) | both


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


def both_memory(visual: SceneMemory, llm: SceneMemory) -> SceneMemory:
    """(S, Tv + Tl, max(Dv, Dl) + 2): the visual tokens, then H_LLM, each padded and tagged by source."""
    width = max(visual.states.shape[-1], llm.states.shape[-1])
    parts = []
    for source, memory in enumerate((visual, llm)):
        s, m, d = memory.states.shape
        states = np.zeros((s, m, width + 2), np.float16)
        states[..., :d] = memory.states
        states[..., width + source] = 1
        parts.append(states)
    return SceneMemory(visual.tokens, np.concatenate(parts, axis=1), np.concatenate([visual.mask, llm.mask], axis=1),
                       f"both:{visual.source.partition(':')[2]}+{llm.source}")


def source_parts(source: str) -> tuple[str, str | None, str | None]:
    """A memory's source → (kind, visual encoder, llm source): llm:<hash> | visual:<encoder> | both:<encoder>+llm:<hash>."""
    kind, _, what = source.partition(":")
    if kind == "both":
        encoder, _, llm = what.partition("+")
        return kind, encoder, llm
    return (kind, None, source) if kind == "llm" else (kind, what, None)


def scene_memory(dataset: Dataset, kind: str, tokens: list[str], encoder: str = "bev") -> SceneMemory:
    """kind: llm | visual | both."""
    if kind not in MEMORIES:
        raise ConfigError(f"memory must be one of {MEMORIES}, got {kind!r}")
    if kind == "llm":
        return llm_memory(dataset, tokens)
    if kind == "visual":
        return visual_memory(dataset, encoder, tokens)
    return both_memory(visual_memory(dataset, encoder, tokens), llm_memory(dataset, tokens))
