"""Trajectory vocabulary: seeded k-means++ + Lloyd over expert futures, chunked BLAS distances.

Feature space: each pose ``[x, y, h]`` becomes ``[x, y, w cos h, w sin h]`` (``w`` =
``heading_weight_m``), so squared distances are metres² and a heading difference ``Δ`` costs
``(2 w sin(Δ/2))² ≈ (w Δ)²`` — a heading error of 0.1 rad weighs like 0.1 w metres, and headings
near ±π are neighbours, never opposites. A centroid decodes to poses with ``atan2`` of its mean
sine and cosine.

Speed: assignment is ``argmin ‖x‖² − 2 x·c + ‖c‖²`` over row chunks (one float32 GEMM per chunk,
``chunk_elements`` distances at a time, small enough to stay in cache); the update is one
``bincount`` per feature, accumulated in float64. k-means++ seeding is sequential in K, so it runs
on a seeded subsample of ``init_sample`` *distinct* trajectories (at least 4 K; duplicates such as
the many identical stationary futures could otherwise be drawn twice). Empty clusters are
re-seeded with the farthest points of clusters that can spare one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from clear_data.errors import NoDataError, ShapeError


@dataclass(frozen=True)
class KMeansConfig:
    size: int = 4096  # K, vocabulary entries
    seed: int = 0
    max_iter: int = 30  # Lloyd iterations
    tol: float = 1e-4  # stop when inertia improves by less than this fraction
    heading_weight_m: float = 2.0  # metres per unit of (cos h, sin h)
    init_sample: int = 32768  # k-means++ seeding subsample (raised to 4 K, capped at N)
    chunk_elements: int = 1 << 20  # distances per GEMM chunk (rows × K): cache-sized beats big
    dtype: str = "float32"  # distance arithmetic; the update accumulates in float64


@dataclass(frozen=True)
class KMeansResult:
    """centroids (K, D) features; labels (N,); cluster_size (K,) ≥ 1; inertia = Σ squared distances (m²).

    ``seconds`` (seeding, Lloyd) is wall time, for reports only: it is the one non-deterministic field.
    """

    centroids: np.ndarray
    labels: np.ndarray
    cluster_size: np.ndarray
    inertia: float
    iterations: int
    converged: bool
    seconds: tuple[float, float] = (0.0, 0.0)


def trajectory_features(poses, heading_weight_m: float) -> np.ndarray:
    """(N, T, 3) poses → (N, 4 T) float64 ``[x, y, w cos h, w sin h]`` per pose."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ShapeError(f"vocabulary: poses must be (N, T, 3), got {poses.shape}")
    if not np.isfinite(poses).all():
        bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
        raise ShapeError(f"vocabulary: non-finite poses in rows {bad[:20].tolist()}")
    h = poses[..., 2]
    feats = np.stack([poses[..., 0], poses[..., 1], heading_weight_m * np.cos(h), heading_weight_m * np.sin(h)], axis=-1)
    return feats.reshape(poses.shape[0], -1)  # (N, 4T)


def features_to_poses(features, heading_weight_m: float) -> np.ndarray:
    """(N, 4 T) features (e.g. centroids) → (N, T, 3) poses; heading = atan2 of the mean sine/cosine."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] % 4:
        raise ShapeError(f"vocabulary: features must be (N, 4T), got {f.shape}")
    f = f.reshape(f.shape[0], -1, 4)  # (N, T, 4)
    return np.stack([f[..., 0], f[..., 1], np.arctan2(f[..., 3], f[..., 2])], axis=-1)


def assign(features, centroids, chunk_elements: int = 1 << 20) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centroid of every row → labels (N,) int64, squared distances (N,) float64.

    Ties go to the lowest centroid index (``argmin``); arithmetic in the centroids' dtype.
    """
    x = np.asarray(features)
    c = np.asarray(centroids)
    x = x.astype(c.dtype, copy=False)
    n, k = x.shape[0], c.shape[0]
    c_sq = np.einsum("kd,kd->k", c, c)  # (K,)
    c_neg2 = -2.0 * c  # (K, D); folding the factor into the GEMM saves a pass over the distances
    labels = np.empty(n, dtype=np.int64)
    dist = np.empty(n, dtype=np.float64)
    rows = max(1, chunk_elements // max(k, 1))
    for start in range(0, n, rows):  # chunks over trajectories, each one GEMM
        xs = x[start:start + rows]  # (B, D)
        d = xs @ c_neg2.T  # (B, K)
        d += c_sq
        best = np.argmin(d, axis=1)  # (B,)
        x_sq = np.einsum("bd,bd->b", xs, xs)  # (B,)
        labels[start:start + rows] = best
        dist[start:start + rows] = np.maximum(d[np.arange(len(xs)), best].astype(np.float64) + x_sq, 0.0)
    return labels, dist


def kmeans_plus_plus(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Arthur & Vassilvitskii seeding: each new centre drawn ∝ squared distance → (k,) row indices.

    ``x`` (n, D) should hold distinct rows: distances use ``‖x‖² − 2 x·c + ‖c‖²`` (one matrix-vector
    product per centre, in ``x.dtype``), so only a chosen row is known to be exactly 0 away.
    Bits do not depend on the BLAS thread count (checked for the GEMM of :func:`assign` too).
    """
    n = x.shape[0]
    if n < k:
        raise NoDataError(f"k-means++: {n} distinct trajectories in the seeding sample, cannot place {k} centres")
    x_sq = np.einsum("nd,nd->n", x, x)  # (n,)
    chosen = np.empty(k, dtype=np.int64)
    d2 = np.full(n, np.inf)  # (n,) float64, squared distance to the nearest chosen centre
    idx = int(rng.integers(n))
    for i in range(k):  # sequential by definition; each step is one O(n D) matrix-vector product
        chosen[i] = idx
        # numpy's own single-threaded loop, not BLAS: a threaded gemv per step stalls on a busy machine,
        # and ``c @ x.T`` would even change bits with the BLAS thread count
        new = x_sq - 2.0 * np.einsum("nd,d->n", x, x[idx]) + x_sq[idx]  # (n,)
        np.minimum(d2, np.maximum(new, 0.0), out=d2)
        d2[idx] = 0.0
        if i + 1 == k:
            break
        cum = np.cumsum(d2)
        if cum[-1] <= 0.0:
            raise NoDataError(f"k-means++: only {i + 1} separable trajectories in the seeding sample, cannot place {k} centres")
        idx = min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), n - 1)
    return chosen


def _update(x64: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Cluster means (k, D) float64 and sizes (k,); empty clusters get NaN rows."""
    counts = np.bincount(labels, minlength=k)  # (k,)
    sums = np.stack([np.bincount(labels, weights=x64[:, j], minlength=k) for j in range(x64.shape[1])], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / counts[:, None]
    return means, counts


def _reseed_empty(labels: np.ndarray, dist: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Move the farthest points of clusters with ≥ 2 members into the empty clusters (in index order)."""
    labels = labels.copy()
    counts = counts.copy()
    order = np.argsort(-dist, kind="stable")  # farthest first
    cursor = 0
    for empty in np.flatnonzero(counts == 0):  # rare; a handful per run at most
        while counts[labels[order[cursor]]] < 2:
            cursor += 1
        point = order[cursor]
        counts[labels[point]] -= 1
        labels[point] = empty
        counts[empty] = 1
        cursor += 1
    return labels


def kmeans(features, config: KMeansConfig = KMeansConfig()) -> KMeansResult:
    """Seeded k-means++ + Lloyd on (N, D) features; the same inputs and config give the same bits."""
    x64 = np.ascontiguousarray(features, dtype=np.float64)
    n, k = x64.shape[0], config.size
    if k < 1:
        raise ShapeError(f"k-means: size must be >= 1, got {k}")
    if n < k:
        raise NoDataError(f"k-means: {n} trajectories cannot make {k} clusters (lower --size)")
    rng = np.random.default_rng(config.seed)
    start = time.perf_counter()
    dtype = np.dtype(config.dtype)
    centre = x64.mean(axis=0)  # centring keeps the float32 ‖x‖² − 2 x·c + ‖c‖² well conditioned
    xc = x64 - centre
    x = xc.astype(dtype)
    distinct = np.unique(xc, axis=0)  # (U, D) sorted rows: independent of input order
    if len(distinct) < k:
        raise NoDataError(f"k-means: {len(distinct)} distinct trajectories (of {n}) cannot make {k} clusters (lower --size)")
    m = min(len(distinct), max(config.init_sample, 4 * k))
    sample = distinct[np.sort(rng.permutation(len(distinct))[:m])]  # (m, D)
    centroids = sample[kmeans_plus_plus(sample.astype(dtype), k, rng)]  # (K, D) float64
    seeded = time.perf_counter()

    prev_inertia = np.inf
    labels = None
    converged = False
    iterations = 0
    for iterations in range(1, config.max_iter + 1):
        new_labels, dist = assign(x, centroids.astype(dtype), config.chunk_elements)
        inertia = float(dist.sum())
        means, counts = _update(xc, new_labels, k)
        if (counts == 0).any():
            new_labels = _reseed_empty(new_labels, dist, counts)
            means, counts = _update(xc, new_labels, k)
        stable = labels is not None and np.array_equal(new_labels, labels)
        labels, centroids = new_labels, means
        if stable or prev_inertia - inertia <= config.tol * inertia:
            converged = True
            break
        prev_inertia = inertia
    final_dist = np.einsum("nd,nd->n", xc - centroids[labels], xc - centroids[labels])
    seconds = (seeded - start, time.perf_counter() - seeded)
    return KMeansResult(centroids + centre, labels, counts, float(final_dist.sum()), iterations, converged, seconds)


@dataclass(frozen=True)
class Vocabulary:
    """poses (K, T, 3) ego frame; cluster_size (K,); labels (N,) entry of every input trajectory."""

    poses: np.ndarray
    cluster_size: np.ndarray
    labels: np.ndarray
    inertia: float
    iterations: int
    converged: bool
    seconds: tuple[float, float] = (0.0, 0.0)  # k-means++ seeding, Lloyd (wall time)


def build_vocabulary(poses, config: KMeansConfig = KMeansConfig()) -> Vocabulary:
    """(N, T, 3) expert futures → K entries, each the mean of its cluster (headings via atan2)."""
    result = kmeans(trajectory_features(poses, config.heading_weight_m), config)
    entries = features_to_poses(result.centroids, config.heading_weight_m)
    return Vocabulary(entries, result.cluster_size, result.labels, result.inertia, result.iterations, result.converged,
                      result.seconds)
