"""What a reader looks at after the VAE trains: the latent space coloured by maneuver, the confusion matrix."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clear_data.trajectory.maneuvers import MANEUVER_NAMES

LATENTS_PNG = "latents.png"
CONFUSION_PNG = "confusion.png"


def project_2d(codes: np.ndarray) -> np.ndarray:
    """(N, Z) → (N, 2): the two leading principal components (deterministic sign: largest loading positive)."""
    centred = codes - codes.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt[:2].copy()
    for axis in axes:
        axis *= np.sign(axis[np.argmax(np.abs(axis))])
    return centred @ axes.T


def plot_latents(run_dir: Path, codes: np.ndarray, maneuver: np.ndarray, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xy = project_2d(codes)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    for code in np.unique(maneuver):
        keep = maneuver == code
        ax.scatter(xy[keep, 0], xy[keep, 1], s=6, alpha=0.7, label=f"{MANEUVER_NAMES[code]} ({keep.sum()})")
    ax.set_xlabel("latent PC 1")
    ax.set_ylabel("latent PC 2")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    path = Path(run_dir) / LATENTS_PNG
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_confusion(run_dir: Path, matrix: np.ndarray) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = np.flatnonzero(matrix.sum(axis=0) + matrix.sum(axis=1))
    m = matrix[np.ix_(present, present)]
    names = [MANEUVER_NAMES[i] for i in present]
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(names), 0.8 + 0.6 * len(names)))
    ax.imshow(m / np.maximum(m.sum(axis=1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for (i, j), v in np.ndenumerate(m):
        ax.text(j, i, str(v), ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true (held-out experts)")
    fig.tight_layout()
    path = Path(run_dir) / CONFUSION_PNG
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
