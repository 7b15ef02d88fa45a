"""PCA basis of expert trajectories: the frozen linear decoder of CLEAR's generator.

Encoding: each pose ``[x, y, h]`` becomes ``[x, y, s·θ]`` where ``θ`` is the heading *unwrapped
along the trajectory from the ego's heading 0* (cumulative sum of wrapped increments) and ``s`` =
``heading_scale_m`` metres per radian. Unwrapping makes a U-turn whose raw headings jump from
+3.1 to −3.1 a smooth ramp to 3.2, so the wrap-around never reaches the linear algebra; decoding
wraps ``θ`` back to [−π, π). The scale puts headings on the metre scale of positions so the
variance target cannot ignore them (1 rad of heading weighs like ``s`` metres).

Components are the principal axes of the centred features (SVD, float64) with a fixed sign (the
largest-magnitude entry of each component is positive), so the same data give the same bits.
The count is the smallest reaching ``variance_target`` of the total variance, or a fixed count.
The torch twin is :mod:`clear_models.nn.pca_codec`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import NoDataError, ShapeError

DEFAULT_HEADING_SCALE_M = 10.0


@dataclass(frozen=True)
class PcaBasis:
    """mean (D,), components (K, D) orthonormal rows, explained_variance (K,) in feature units²,
    explained_variance_ratio (K,); D = 3 ``num_poses``."""

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    explained_variance_ratio: np.ndarray
    heading_scale_m: float
    num_poses: int

    def __post_init__(self) -> None:
        d = 3 * self.num_poses
        if self.mean.shape != (d,) or self.components.ndim != 2 or self.components.shape[1] != d:
            raise ShapeError(f"pca: mean {self.mean.shape} / components {self.components.shape} do not fit {self.num_poses} poses")
        k = self.components.shape[0]
        if self.explained_variance.shape != (k,) or self.explained_variance_ratio.shape != (k,):
            raise ShapeError(f"pca: {k} components but explained variance of shape {self.explained_variance.shape}")
        if not self.heading_scale_m > 0:
            raise ShapeError(f"pca: heading_scale_m must be > 0, got {self.heading_scale_m}")

    @property
    def n_components(self) -> int:
        return self.components.shape[0]


@dataclass(frozen=True)
class ReconstructionErrors:
    """Per-pose errors over a batch: waypoint = Euclidean (x, y) distance, heading = wrapped |Δh|."""

    mean_waypoint_m: float
    max_waypoint_m: float
    mean_heading_deg: float
    max_heading_deg: float


def _check_poses(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or poses.shape[1] < 1:
        raise ShapeError(f"pca: poses must be (N, T, 3), got {poses.shape}")
    if not np.isfinite(poses).all():
        bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
        raise ShapeError(f"pca: non-finite poses in rows {bad[:20].tolist()}")
    return poses


def unwrap_headings(headings) -> np.ndarray:
    """(N, T) headings relative to an ego at heading 0 → continuous headings (cumulated wrapped steps)."""
    h = np.asarray(headings, dtype=np.float64)
    steps = np.diff(h, axis=-1, prepend=0.0)  # (N, T), first step from the ego's heading 0
    return np.cumsum(np.arctan2(np.sin(steps), np.cos(steps)), axis=-1)


def wrap_angle(angle):
    """[−π, π) principal value; works for numpy arrays and torch tensors alike."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def pose_features(poses, heading_scale_m: float = DEFAULT_HEADING_SCALE_M) -> np.ndarray:
    """(N, T, 3) poses → (N, 3 T) ``[x, y, s·θ_unwrapped]`` per pose."""
    poses = _check_poses(poses)
    theta = unwrap_headings(poses[..., 2])  # (N, T)
    feats = np.stack([poses[..., 0], poses[..., 1], heading_scale_m * theta], axis=-1)  # (N, T, 3)
    return feats.reshape(poses.shape[0], -1)


def features_to_poses(features, heading_scale_m: float = DEFAULT_HEADING_SCALE_M, wrap: bool = True) -> np.ndarray:
    """(N, 3 T) features → (N, T, 3) poses; ``wrap`` maps headings to [−π, π)."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] % 3:
        raise ShapeError(f"pca: features must be (N, 3T), got {f.shape}")
    f = f.reshape(f.shape[0], -1, 3).copy()  # (N, T, 3)
    f[..., 2] /= heading_scale_m
    if wrap:
        f[..., 2] = wrap_angle(f[..., 2])
    return f


def fit_pca(poses, *, variance_target: float | None = 0.995, n_components: int | None = None,
            heading_scale_m: float = DEFAULT_HEADING_SCALE_M) -> PcaBasis:
    """Fit on (N, T, 3) trajectories; K = ``n_components`` if given, else the ``variance_target`` count."""
    poses = _check_poses(poses)
    if variance_target is None and n_components is None:
        raise ShapeError("pca: give variance_target or n_components")
    n, t = poses.shape[:2]
    d = 3 * t
    if n < 2:
        raise NoDataError(f"pca: need at least 2 trajectories to fit, got {n}")
    x = pose_features(poses, heading_scale_m)  # (N, D)
    mean = x.mean(axis=0)  # (D,)
    _, sing, vt = np.linalg.svd(x - mean, full_matrices=False)  # (r,), (r, D); r = min(N, D)
    variance = sing**2 / (n - 1)  # (r,)
    total = variance.sum()
    ratio = variance / total if total > 0 else np.zeros_like(variance)
    if n_components is not None:
        if not 1 <= n_components <= min(d, len(sing)):
            raise ShapeError(f"pca: n_components must be in 1..{min(d, len(sing))}, got {n_components}")
        k = n_components
    else:
        if not 0.0 < variance_target <= 1.0:
            raise ShapeError(f"pca: variance_target must be in (0, 1], got {variance_target}")
        reached = np.cumsum(ratio) >= variance_target - 1e-12
        k = int(np.argmax(reached)) + 1 if reached.any() else len(ratio)
    comps = vt[:k]  # (K, D)
    pivot = np.argmax(np.abs(comps), axis=1)  # (K,)
    comps = comps * np.where(comps[np.arange(k), pivot] < 0, -1.0, 1.0)[:, None]
    return PcaBasis(mean, np.ascontiguousarray(comps), variance[:k].copy(), ratio[:k].copy(), float(heading_scale_m), t)


def encode(poses, basis: PcaBasis) -> np.ndarray:
    """(N, T, 3) poses → (N, K) coefficients."""
    poses = _check_poses(poses)
    if poses.shape[1] != basis.num_poses:
        raise ShapeError(f"pca: basis has {basis.num_poses} poses, got trajectories of {poses.shape[1]}")
    return (pose_features(poses, basis.heading_scale_m) - basis.mean) @ basis.components.T


def decode(coefficients, basis: PcaBasis, wrap: bool = True) -> np.ndarray:
    """(N, K) coefficients → (N, T, 3) poses."""
    c = np.asarray(coefficients, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != basis.n_components:
        raise ShapeError(f"pca: coefficients must be (N, {basis.n_components}), got {c.shape}")
    return features_to_poses(c @ basis.components + basis.mean, basis.heading_scale_m, wrap)


def reconstruction_errors(poses, basis: PcaBasis) -> ReconstructionErrors:
    """Errors of ``decode(encode(poses))`` against ``poses``; NaN for an empty batch."""
    poses = _check_poses(poses) if len(poses) else np.zeros((0, basis.num_poses, 3))
    if not len(poses):
        return ReconstructionErrors(*(float("nan"),) * 4)
    rec = decode(encode(poses, basis), basis)  # (N, T, 3)
    way = np.hypot(rec[..., 0] - poses[..., 0], rec[..., 1] - poses[..., 1])  # (N, T)
    head = np.degrees(np.abs(wrap_angle(rec[..., 2] - poses[..., 2])))  # (N, T)
    return ReconstructionErrors(float(way.mean()), float(way.max()), float(head.mean()), float(head.max()))
