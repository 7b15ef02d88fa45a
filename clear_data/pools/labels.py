"""Scheme statistics and the k_opt rule, as pure functions of arrays.

A scene's pool holds M candidates, each tagged with the scheme it belongs to (``scheme_index``
(M,) in 0 … S−1). Per scheme: max / mean / top-5 mean of a score, the share of candidates with
NC = 0 and with DAC = 0, the pairwise diversity and the mean distance to the expert. Distances
are average displacements over the 8 waypoints (x, y only, metres).

k_opt is the scheme of highest *value*; the value is configurable (:class:`KOptRule`): by
default the best candidate's score (the paper's rule: what a selector picking the best of N
could reach), optionally minus ``cost_per_candidate · N`` to price compute. Schemes tied on it
(within ``tie_tolerance``) are separated by a secondary value, by default the scheme's *mean*
score — among schemes whose best candidate is equally good, the one whose candidates are good
on the whole is the safer bet for a scorer that is not perfect — and remaining ties go to the
cheaper scheme: smaller N first, then the smaller scheme id (lower α).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ConfigError, ShapeError

VALUES = ("max", "mean", "top5_mean")
TIE_BREAKS = VALUES + ("none",)
_BROADCAST_MAX_N = 96


@dataclass(frozen=True)
class SchemeStats:
    """Per scheme (S,) each; NaN where a scheme holds no candidate."""

    max: np.ndarray
    mean: np.ndarray
    top5_mean: np.ndarray
    share_nc0: np.ndarray
    share_dac0: np.ndarray

    def value(self, name: str) -> np.ndarray:
        if name not in VALUES:
            raise ConfigError(f"k_opt value must be one of {VALUES}, got {name!r}")
        return getattr(self, name)


@dataclass(frozen=True)
class KOptRule:
    value: str = "max"  # which SchemeStats field is a scheme's value
    cost_per_candidate: float = 0.0  # subtracted per candidate: value − cost · N
    tie_tolerance: float = 0.0  # values within this of the best count as ties
    tie_break: str = "mean"  # SchemeStats field that separates tied schemes ("none": cheapest directly)

    def __post_init__(self) -> None:
        if self.value not in VALUES:
            raise ConfigError(f"k_opt value must be one of {VALUES}, got {self.value!r}")
        if self.tie_break not in TIE_BREAKS:
            raise ConfigError(f"k_opt tie_break must be one of {TIE_BREAKS}, got {self.tie_break!r}")
        if not self.cost_per_candidate >= 0 or not self.tie_tolerance >= 0:
            raise ConfigError(f"k_opt cost_per_candidate and tie_tolerance must be >= 0, got "
                              f"{self.cost_per_candidate}, {self.tie_tolerance}")


def _check_index(scheme_index: np.ndarray, num_schemes: int, m: int) -> np.ndarray:
    index = np.asarray(scheme_index)
    if index.shape != (m,) or (m and (index.min() < 0 or index.max() >= num_schemes)):
        raise ShapeError(f"scheme_index must be ({m},) in 0..{num_schemes - 1}, got shape {index.shape}")
    return index.astype(np.int64)


def scheme_stats(score, nc, dac, scheme_index, num_schemes: int, top_k: int = 5) -> SchemeStats:
    """Statistics of one score (pdms or epdms) per scheme.  (M,) inputs → (S,) fields"""
    score = np.asarray(score, dtype=np.float64)
    index = _check_index(scheme_index, num_schemes, len(score))
    count = np.bincount(index, minlength=num_schemes).astype(np.float64)  # (S,)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(index, weights=score, minlength=num_schemes) / count
        share_nc0 = np.bincount(index, weights=np.asarray(nc) == 0, minlength=num_schemes) / count
        share_dac0 = np.bincount(index, weights=np.asarray(dac) == 0, minlength=num_schemes) / count
    order = np.lexsort((-score, index))  # by scheme, best first
    ranked = score[order]  # (M,)
    start = np.concatenate([[0], np.cumsum(count[:-1])]).astype(np.int64)  # (S,) first row of each scheme
    rank = np.arange(len(score)) - start[index[order]]  # (M,) 0 = best in its scheme
    top = rank < top_k
    with np.errstate(invalid="ignore", divide="ignore"):
        top5 = np.bincount(index[order][top], weights=ranked[top], minlength=num_schemes) / np.minimum(count, top_k)
    best = np.full(num_schemes, np.nan)
    best[index[order][rank == 0]] = ranked[rank == 0]
    return SchemeStats(best, mean, top5, share_nc0, share_dac0)


def mean_pairwise_distance(xy: np.ndarray) -> np.ndarray:
    """Mean over pairs i < j of the average waypoint distance.  (G, n, T, 2) → (G,); NaN for n < 2

    Small groups broadcast all pairs at once; large ones run one C ``pdist`` per (group, step),
    which beats an (n, n) broadcast from n ≈ 100 on.
    """
    g, n, t = xy.shape[:3]
    if n < 2:
        return np.full(g, np.nan)
    if n <= _BROADCAST_MAX_N:
        d = np.sqrt(((xy[:, :, None] - xy[:, None]) ** 2).sum(-1))  # (G, n, n, T), diagonal 0
        return d.sum(axis=(1, 2, 3)) / (t * n * (n - 1))
    from scipy.spatial.distance import pdist

    total = np.array([[pdist(xy[i, :, k]).sum() for k in range(t)] for i in range(g)])  # (G, T)
    return total.sum(axis=1) / (t * n * (n - 1) / 2)


def scheme_geometry(poses, expert, scheme_index, sizes) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise diversity and mean distance to the expert per scheme, in metres.

    poses (M, 8, 3) ordered by scheme id with ``sizes[s]`` rows each; expert (8, 3) → (S,), (S,).
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    index = _check_index(scheme_index, len(sizes), len(poses))
    if (np.bincount(index, minlength=len(sizes)) != sizes).any() or (np.diff(index) < 0).any():
        raise ShapeError("scheme_geometry: candidates must be grouped by scheme id with sizes[s] rows each")
    xy = np.asarray(poses, dtype=np.float64)[..., :2]  # (M, 8, 2)
    to_expert = np.sqrt(((xy - np.asarray(expert)[None, :, :2]) ** 2).sum(-1)).mean(-1)  # (M,)
    with np.errstate(invalid="ignore", divide="ignore"):
        expert_distance = np.bincount(index, weights=to_expert, minlength=len(sizes)) / sizes
    diversity = np.full(len(sizes), np.nan)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])  # (S,)
    for n in np.unique(sizes):  # one batched call per distinct N, not per candidate
        schemes = np.flatnonzero(sizes == n)
        rows = start[schemes][:, None] + np.arange(n)  # (G, n)
        diversity[schemes] = mean_pairwise_distance(xy[rows])
    return diversity, expert_distance


def scheme_values(stats: SchemeStats, sizes, rule: KOptRule) -> np.ndarray:
    """The value k_opt maximises, per scheme.  → (..., S)"""
    return stats.value(rule.value) - rule.cost_per_candidate * np.asarray(sizes, dtype=np.float64)


def tie_values(stats: SchemeStats, rule: KOptRule) -> np.ndarray | None:
    """The secondary value that separates tied schemes, per scheme (None: no tie-break).  → (S,)"""
    return None if rule.tie_break == "none" else stats.value(rule.tie_break)


def k_opt(values, sizes, tie_tolerance: float = 0.0, secondary=None) -> np.ndarray:
    """Index of the best scheme per scene; ties go to the highest ``secondary`` value, then smaller N,
    then the smaller id.

    values (Z, S) or (S,), secondary None or like ``values``, sizes (S,) → (Z,) int64 or a scalar
    """
    values = np.asarray(values, dtype=np.float64)
    sizes = np.asarray(sizes, dtype=np.int64)
    if values.shape[-1:] != sizes.shape:
        raise ShapeError(f"k_opt: values {values.shape} do not end in {len(sizes)} schemes")
    if np.isnan(values).any():
        bad = np.unique(np.nonzero(np.isnan(values))[0]).tolist()
        raise ShapeError(f"k_opt: NaN scheme values (rows {bad[:20]})")
    best = values.max(axis=-1, keepdims=True)  # (Z, 1)
    tied = values >= best - tie_tolerance  # (Z, S)
    if secondary is not None:
        among = np.where(tied, np.nan_to_num(np.asarray(secondary, dtype=np.float64), nan=-np.inf), -np.inf)
        tied &= among >= among.max(axis=-1, keepdims=True)
    cost_rank = np.argsort(np.lexsort((np.arange(len(sizes)), sizes)))  # (S,) 0 = cheapest
    choice = np.argmin(np.where(tied, cost_rank, len(sizes)), axis=-1)
    return choice.astype(np.int64)
