"""Rows of the ``candidates``, ``schemes`` and ``labels`` tables from scene pools (no partition column).

Every metric set the schemas declare gets its columns; a set that was not computed is null.
Arrays are concatenated over the scenes of a chunk first, so no Python loop runs per candidate.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pyarrow as pa

from clear_data.errors import NoDataError
from clear_data.pools.labels import KOptRule
from clear_data.pools.metrics import ALL_METRICS, column
from clear_data.pools.pool import ScenePool
from clear_data.pools.schemes import SchemeGrid
from clear_data.tables.codecs import nested


def metrics_label(metrics: Sequence[str]) -> str:
    return ",".join(v.name for v in ALL_METRICS if v.name in metrics)


def rule_label(rule: KOptRule) -> str:
    """e.g. ``max - 0.0*n, ties by mean``: the k_opt rule a labels row was made with."""
    tol = f" (within {rule.tie_tolerance!r})" if rule.tie_tolerance else ""
    return f"{rule.value} - {rule.cost_per_candidate!r}*n, ties{tol} by {rule.tie_break}"


def _strings(value: str, n: int) -> pa.Array:
    return pa.repeat(pa.scalar(value, pa.string()), n)


def _steps(values: np.ndarray) -> pa.Array:
    values = np.asarray(values, dtype=np.int64)
    return pa.array(values, pa.int64(), mask=values < 0)


def _score_arrays(scores: dict[str, np.ndarray], computed: Sequence[str], n: int, prefix: str = "") -> dict[str, pa.Array]:
    out = {}
    for version in ALL_METRICS:
        names = [(name, pa.float64()) for name in version.columns] + ([] if prefix else list(version.provenance))
        for name, dtype in names:
            key = column(version, name)
            if version.name not in computed:
                out[prefix + key] = pa.nulls(n, dtype)
            elif dtype == pa.int64():
                out[prefix + key] = _steps(scores[key])
            elif dtype == pa.string():
                out[prefix + key] = pa.array([t or None for t in scores[key].tolist()], pa.string())
            else:
                out[prefix + key] = pa.array(np.asarray(scores[key], dtype=np.float64), pa.float64())
    return out


def _scheme_rows(pools: Sequence[ScenePool], log_name: str, grid: SchemeGrid, per_scene: int, ids: np.ndarray) -> dict:
    """The columns every pool table starts with: scene, log, and the scheme of each row (``ids`` (R,))."""
    alpha, sizes = grid.scheme_arrays()
    return {"scene_token": pa.array(np.repeat([p.scene_token for p in pools], per_scene).tolist(), pa.string()),
            "log_name": _strings(log_name, len(ids)), "scheme_id": pa.array(ids, pa.int64()),
            "alpha": pa.array(alpha[ids], pa.float64()), "n": pa.array(sizes[ids], pa.int64())}


def candidates_table(pools: Sequence[ScenePool], log_name: str, grid: SchemeGrid, checkpoint: str,
                     computed: Sequence[str]) -> pa.Table:
    _check(pools)
    rows = grid.total_candidates * len(pools)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in pools])

    data = {
        **_scheme_rows(pools, log_name, grid, grid.total_candidates, cat("scheme_index")),
        "candidate_index": pa.array(cat("candidate_index"), pa.int64()),
        "poses": nested(cat("poses"), pa.float64()),
        "anchor": pa.array(cat("anchor"), pa.int64()),
        "latent": nested(cat("latent"), pa.float64()),
        "checkpoint": _strings(checkpoint, rows),
        "seed": pa.array(np.concatenate([p.seeds[p.scheme_index] for p in pools]), pa.int64()),
        "metrics": _strings(metrics_label(computed), rows),
    }
    scores = {k: np.concatenate([p.scores[k] for p in pools]) for k in pools[0].scores}
    data.update(_score_arrays(scores, computed, rows))
    return pa.table(data)


def schemes_table(pools: Sequence[ScenePool], log_name: str, grid: SchemeGrid, computed: Sequence[str]) -> pa.Table:
    _check(pools)
    s = grid.num_schemes
    rows = s * len(pools)
    data = {
        **_scheme_rows(pools, log_name, grid, s, np.tile(np.arange(s, dtype=np.int64), len(pools))),
        "seed": pa.array(np.concatenate([p.seeds for p in pools]), pa.int64()),
        "metrics": _strings(metrics_label(computed), rows),
    }
    for metric in (v.name for v in ALL_METRICS):
        for stat in ("max", "mean", "top5_mean", "share_nc0", "share_dac0"):
            if metric in computed:
                values = np.concatenate([getattr(p.labels[metric].stats, stat) for p in pools])
                data[f"{metric}_{stat}"] = pa.array(values, pa.float64())
            else:
                data[f"{metric}_{stat}"] = pa.nulls(rows, pa.float64())
    data["diversity_m"] = pa.array(np.concatenate([p.diversity for p in pools]), pa.float64())
    data["expert_distance_m"] = pa.array(np.concatenate([p.expert_distance for p in pools]), pa.float64())
    data["anchors_used"] = pa.array(np.concatenate([_anchors_used(p, s) for p in pools]), pa.int64())
    return pa.table(data)


def _check(pools: Sequence[ScenePool]) -> None:
    if not pools:
        raise NoDataError("pool tables need at least one scene pool (a chunk whose scenes all failed writes none)")


def _anchors_used(pool: ScenePool, num_schemes: int) -> np.ndarray:
    """Distinct non-negative anchors per scheme.  → (S,)"""
    valid = pool.anchor >= 0
    width = int(pool.anchor.max()) + 1 if valid.any() else 1
    seen = np.zeros((num_schemes, width), dtype=bool)
    seen[pool.scheme_index[valid], pool.anchor[valid]] = True
    return seen.sum(axis=1).astype(np.int64)


def labels_table(pools: Sequence[ScenePool], log_name: str, grid: SchemeGrid, computed: Sequence[str],
                 label_metric: str, rule: KOptRule) -> pa.Table:
    _check(pools)
    z = len(pools)
    alpha, sizes = grid.scheme_arrays()
    k = np.array([p.labels[label_metric].k_opt for p in pools], dtype=np.int64)
    values = np.stack([p.labels[label_metric].values for p in pools])  # (Z, S)
    data = {
        "scene_token": pa.array([p.scene_token for p in pools], pa.string()),
        "log_name": _strings(log_name, z),
        "metrics": _strings(metrics_label(computed), z),
        "label_metric": _strings(label_metric, z),
        "k_opt_rule": _strings(rule_label(rule), z),
        "num_positives": pa.array([p.num_positives for p in pools], pa.int64()),
        "k_opt": pa.array(k, pa.int64()),
        "k_opt_alpha": pa.array(alpha[k], pa.float64()),
        "k_opt_n": pa.array(sizes[k], pa.int64()),
        "k_opt_value": pa.array(values[np.arange(z), k], pa.float64()),
        "scheme_values": nested(values, pa.float64()),
        "scheme_alpha": nested(np.tile(alpha, (z, 1)), pa.float64()),
        "scheme_n": nested(np.tile(sizes, (z, 1)), pa.int64()),
    }
    for metric in (v.name for v in ALL_METRICS):
        if metric in computed:
            data[f"{metric}_k_opt"] = pa.array([p.labels[metric].k_opt for p in pools], pa.int64())
            data[f"{metric}_scheme_values"] = nested(np.stack([p.labels[metric].values for p in pools]), pa.float64())
            data[f"{metric}_best"] = pa.array([float(np.max(p.scores[metric])) for p in pools], pa.float64())
        else:
            data[f"{metric}_k_opt"] = pa.nulls(z, pa.int64())
            data[f"{metric}_scheme_values"] = pa.nulls(z, pa.list_(pa.float64()))
            data[f"{metric}_best"] = pa.nulls(z, pa.float64())
    expert = {}
    for version in ALL_METRICS:
        if version.name not in computed:
            continue
        for name in version.columns:
            key = column(version, name)
            expert[key] = np.concatenate([p.labels[version.name].expert[key] for p in pools])
    data.update(_score_arrays(expert, computed, z, prefix="expert_"))
    return pa.table(data)
