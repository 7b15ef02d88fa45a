"""Pictures of pools: a bird's-eye view per scene, a summary against α, the score distribution per
scheme and the k_opt histogram.

Figures are drawn on a bare Agg canvas (no pyplot state), so they work in workers and on
headless machines. Everything is in the scene's rear-axle frame: x forward, y left, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from matplotlib import cm, colors
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from clear_data.geometry import box_corners, ego_corners


@dataclass(frozen=True)
class BevScene:
    """What a BEV picture shows; global-frame inputs are moved into the ego frame when drawn."""

    scene_token: str
    ego_pose: np.ndarray  # (3,) global rear axle x, y, heading
    drivable: np.ndarray  # (P,) shapely polygons, global frame
    agents: np.ndarray  # (A, 5) global x, y, heading, length, width at t = 0
    expert: np.ndarray  # (8, 3) ego frame
    candidates: np.ndarray  # (M, 8, 3) ego frame
    alpha: np.ndarray  # (M,)
    score: np.ndarray | None = None  # (M,) the label metric of each candidate (colour by score)
    metric: str = "pdms"


def to_ego(xy: np.ndarray, ego_pose: np.ndarray) -> np.ndarray:
    """(..., 2) global points → ego rear-axle frame."""
    c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
    d = np.asarray(xy, dtype=np.float64) - ego_pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def draw_bev(scene: BevScene, path: Path, extent_m: float = 50.0, color_by: str = "alpha") -> Path:
    """Map polygons, agent boxes, the ego, candidates coloured by α (or by score) and the expert → PNG."""
    fig = Figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot()
    polygons = [to_ego(shapely.get_coordinates(shapely.get_exterior_ring(p)), scene.ego_pose) for p in scene.drivable]
    ax.add_collection(PolyCollection(polygons, facecolor="#e6e6e6", edgecolor="#b0b0b0", linewidth=0.4, zorder=0))
    if len(scene.agents):
        a = scene.agents
        corners = box_corners(a[:, :3], a[:, 3] / 2.0, a[:, 4] / 2.0)  # (A, 4, 2)
        ax.add_collection(PolyCollection(list(to_ego(corners, scene.ego_pose)), facecolor="#f4a582",
                                         edgecolor="#b2182b", linewidth=0.6, zorder=2))
    ego = ego_corners(np.zeros((1, 3)))
    ax.add_collection(PolyCollection(list(ego), facecolor="#4393c3", edgecolor="#2166ac", zorder=3))
    norm = colors.Normalize(0.0, 1.0)
    by_score = color_by == "score" and scene.score is not None
    value = scene.score if by_score else scene.alpha
    cmap = cm.RdYlGn if by_score else cm.viridis
    origin = np.zeros((len(scene.candidates), 1, 2))
    lines = np.concatenate([origin, scene.candidates[..., :2]], axis=1)  # (M, 9, 2)
    order = np.argsort(value, kind="stable")  # high α (best score) drawn on top
    ax.add_collection(LineCollection(list(lines[order]), colors=cmap(norm(value[order])), linewidths=0.6,
                                     alpha=0.45, zorder=4))
    expert = np.concatenate([np.zeros((1, 2)), scene.expert[:, :2]])
    ax.plot(expert[:, 0], expert[:, 1], color="#d6604d", linewidth=1.4, zorder=5)
    ax.scatter(scene.expert[:, 0], scene.expert[:, 1], marker="*", s=90, color="#d6604d", edgecolor="black",
               linewidth=0.5, zorder=6, label="expert")
    far = max(extent_m, float(np.abs(scene.candidates[..., :2]).max(initial=0.0)) + 5.0)
    ax.set_xlim(-0.3 * far, far)
    ax.set_ylim(-0.65 * far, 0.65 * far)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(f"scene {scene.scene_token}: {len(scene.candidates)} candidates", fontsize=9)
    handles = [Patch(facecolor="#4393c3", edgecolor="#2166ac", label="ego (t = 0)"),
               Patch(facecolor="#f4a582", edgecolor="#b2182b", label="agents and objects (t = 0)"),
               Patch(facecolor="#e6e6e6", edgecolor="#b0b0b0", label="drivable area"),
               Line2D([], [], color=cmap(0.8), linewidth=1.0, label="candidates"),
               Line2D([], [], color="#d6604d", marker="*", markeredgecolor="black", linewidth=1.4, label="expert")]
    ax.legend(handles=handles, loc="upper left", fontsize=7)
    label = f"{scene.metric} of the candidate" if by_score else "α (attraction to the expert)"
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=label)
    return _save(fig, path)


@dataclass(frozen=True)
class SchemeSummary:
    """Per (N, α) cell, averaged over scenes; arrays (R,) each."""

    n: np.ndarray
    alpha: np.ndarray
    score_mean: np.ndarray
    score_max: np.ndarray
    diversity_m: np.ndarray
    expert_distance_m: np.ndarray
    metric: str = "pdms"
    scenes: int = 0


def draw_summary(summary: SchemeSummary, path: Path) -> Path:
    """Score, diversity and distance to the expert against α, one line per N → PNG."""
    fig = Figure(figsize=(13.0, 4.0))
    axes = fig.subplots(1, 3)
    for i, n in enumerate(np.unique(summary.n)):
        rows = np.flatnonzero(summary.n == n)
        rows = rows[np.argsort(summary.alpha[rows])]
        color = cm.tab10(i)
        a = summary.alpha[rows]
        axes[0].plot(a, summary.score_mean[rows], "o-", color=color, label=f"N={n} mean")
        axes[0].plot(a, summary.score_max[rows], "s--", color=color, label=f"N={n} best")
        axes[1].plot(a, summary.diversity_m[rows], "o-", color=color, label=f"N={n}")
        axes[2].plot(a, summary.expert_distance_m[rows], "o-", color=color, label=f"N={n}")
    for ax, label in zip(axes, (summary.metric, "pairwise diversity (m)", "distance to expert (m)")):
        ax.set_xlabel("α")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"pools over {summary.scenes} scenes: {summary.metric} (mean and best of N), diversity, distance to expert")
    fig.tight_layout()
    return _save(fig, path)


@dataclass(frozen=True)
class SchemeScores:
    """Every candidate's score with its scheme, for the distribution per scheme."""

    scheme_id: np.ndarray  # (M,)
    score: np.ndarray  # (M,)
    labels: tuple[str, ...]  # per scheme id: "α=0.2 N=64"
    metric: str = "pdms"


def draw_score_distribution(scores: SchemeScores, path: Path) -> Path:
    """Box plot of the candidates' score per scheme → PNG."""
    fig = Figure(figsize=(max(8.0, 0.55 * len(scores.labels)), 4.2))
    ax = fig.add_subplot()
    groups = [scores.score[scores.scheme_id == k] for k in range(len(scores.labels))]
    ax.boxplot(groups, showfliers=False, whis=(5, 95))
    ax.set_xticks(range(1, len(scores.labels) + 1), scores.labels, rotation=60, fontsize=7)
    ax.set_ylabel(f"{scores.metric} of a candidate (whiskers 5–95 %)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(f"{scores.metric} by scheme over {len(scores.score)} candidates")
    fig.tight_layout()
    return _save(fig, path)


def draw_k_opt_histogram(k_opt: np.ndarray, labels: tuple[str, ...], path: Path, rule: str = "") -> Path:
    """How often each scheme is k_opt → PNG."""
    counts = np.bincount(np.asarray(k_opt, dtype=np.int64), minlength=len(labels))
    fig = Figure(figsize=(max(8.0, 0.55 * len(labels)), 4.0))
    ax = fig.add_subplot()
    ax.bar(range(len(labels)), counts, color="#4393c3")
    ax.set_xticks(range(len(labels)), labels, rotation=60, fontsize=7)
    ax.set_ylabel("scenes")
    ax.set_title(f"k_opt over {int(counts.sum())} scenes" + (f" (rule: {rule})" if rule else ""), fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, path)
