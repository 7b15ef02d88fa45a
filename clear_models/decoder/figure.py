"""The paper's Figure 2 from a decoder run: candidates in physical space and their codes in 2-D, at
α ∈ {0.1, 0.5, 0.9}, for a left-turn and a right-turn held-out scene, at five milestones of training.

Reads the ``figure2/eval_<k>.npz`` snapshots the task writes at every held-out evaluation and picks
five evenly spaced from the first to the last. The 2-D latent projection is fitted per scene on all
its snapshots' codes (and the expert's), so the axes stay put across milestones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clear_data.trajectory.maneuvers import MANEUVER_NAMES
from clear_models.decoder.task import FIGURE_DIR
from clear_models.vae.report import project_2d

FIGURE_PNG = "figure2.png"
MILESTONES = 5


def milestones(paths: list[Path], k: int = MILESTONES) -> list[Path]:
    """``k`` snapshots evenly spaced from the first to the last (all when fewer)."""
    if len(paths) <= k:
        return paths
    return [paths[i] for i in np.unique(np.linspace(0, len(paths) - 1, k).round().astype(int))]


def plot_figure2(run_dir: Path, epochs_per_evaluation: int = 1) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = milestones(sorted((Path(run_dir) / FIGURE_DIR).glob("eval_*.npz")))
    if not paths:
        return None
    snaps = [dict(np.load(p)) for p in paths]
    scenes, alphas = len(snaps[0]["expert"]), snaps[0]["alphas"]
    fig, axes = plt.subplots(2 * scenes, len(snaps), figsize=(2.6 * len(snaps), 2.5 * 2 * scenes), squeeze=False)
    colours = plt.get_cmap("viridis")(np.linspace(0.1, 0.9, len(alphas)))
    for s in range(scenes):
        codes = np.concatenate([np.concatenate([snap["codes"][:, s].reshape(-1, snap["codes"].shape[-1]),
                                                snap["expert_codes"][s:s + 1]]) for snap in snaps])
        flat = project_2d(codes)
        per = len(codes) // len(snaps)
        for m, snap in enumerate(snaps):
            top, bottom = axes[2 * s, m], axes[2 * s + 1, m]
            xy = flat[m * per:(m + 1) * per]
            n = snap["codes"].shape[2]
            for a, alpha in enumerate(alphas):
                for cand in snap["poses"][a, s]:
                    top.plot(cand[:, 1], cand[:, 0], color=colours[a], lw=0.6, alpha=0.6)
                pts = xy[a * n:(a + 1) * n]
                bottom.scatter(pts[:, 0], pts[:, 1], s=5, color=colours[a], label=f"α = {alpha:.1f}")
            top.plot(snap["expert"][s, :, 1], snap["expert"][s, :, 0], "r-", lw=1.8, label="expert")
            bottom.scatter(*xy[-1], marker="*", s=120, color="red", label="expert")
            top.invert_xaxis()  # y to the left, as seen from above with the car facing up
            top.set_aspect("equal", adjustable="datalim")
            epoch = int(snap["evaluation"]) * epochs_per_evaluation
            top.set_title(f"{MANEUVER_NAMES[int(snap['maneuver'][s])]}, epoch {epoch}", fontsize=8)
            top.tick_params(labelsize=6)
            bottom.tick_params(labelsize=6)
        axes[2 * s, 0].set_ylabel("x forward (m)", fontsize=7)
        axes[2 * s + 1, 0].set_ylabel("latent PC 2", fontsize=7)
    axes[1, 0].legend(fontsize=6, loc="best")
    fig.suptitle("CLEAR decoder: candidates (top) and their VAE codes (bottom) at α ∈ {0.1, 0.5, 0.9}, "
                 "held-out scenes, training milestones", fontsize=9)
    fig.tight_layout()
    path = Path(run_dir) / FIGURE_PNG
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
