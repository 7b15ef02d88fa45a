"""``clear-data report``: the paper's ablation (Table 3) measured on held-out scenes, as Markdown + PNG.

Rows, each a submission of the same held-out scenes scored by ``clear-data evaluate``'s code:

* (a) visual-feature scorer, fixed α = 0.5, N = 64 — ``plan --scorer <visual run> --alpha 0.5 --n 64``;
* (b) LLM scorer, fixed scheme — ``plan --alpha 0.5 --n 64``;
* (c) LLM scorer + adaptive scheduler — ``plan``;
* bounds: the expert, PDM-Closed, constant velocity, and the oracle best-of-pool of the
  clear-decoder pools (the best the scorer could pick from every scheme's candidates).

Columns NC, DAC, EP, C, TTC, PDMS (and the EPDMS columns when the dataset has the v2 metric
cache), plus mean N and ms per scene. Beside the table: the scheduler's k_opt confusion (its run's
PNG) and the planner's per-stage latency. Everything goes to ``--out`` (default DATASET/report/).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data.evaluation import baselines
from clear_data.evaluation.submission import write_submission
from clear_data.tables import Dataset, atomic_write_bytes, write_json
from clear_data.tables.splits import heldout_mask
from clear_models.train.checkpoint import run_directory
from pipelines import evaluate, plan

FIXED = (0.5, 64)
COLUMNS = {"pdms": [("NC", "no_at_fault_collisions"), ("DAC", "drivable_area_compliance"), ("EP", "ego_progress"),
                    ("C", "comfort"), ("TTC", "time_to_collision_within_bound"), ("PDMS", "score")],
           "epdms": [("NC", "no_at_fault_collisions"), ("DAC", "drivable_area_compliance"),
                     ("DDC", "driving_direction_compliance"), ("TLC", "traffic_light_compliance"),
                     ("EP", "ego_progress"), ("TTC", "time_to_collision_within_bound"), ("LK", "lane_keeping"),
                     ("HC", "history_comfort"), ("EC", "two_frame_extended_comfort"), ("EPDMS", "score")]}


@dataclass(frozen=True)
class ReportConfig:
    dataset: Path
    out: Path | None = None
    heldout: float = 0.1  # the training jobs' held-out fraction: the report's scenes
    decoder: str = "default"
    scheduler: str = "default"
    scorer: str = "default"  # the LLM scorer run
    visual_scorer: str = "visual"  # the scorer run trained on the visual features (row a)
    workers: int = 1
    progress: bool = True

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path(self.dataset) / "report"


@dataclass(frozen=True)
class Row:
    name: str
    averages: dict[str, dict[str, float | None]]  # metric → NAVSIM column → mean
    mean_n: float | None = None
    ms_per_scene: float | None = None


def metrics_of(dataset: Dataset) -> list[str]:
    return ["pdms"] + (["epdms"] if dataset.has_table("metric_cache_v2") else [])


def run(config: ReportConfig) -> Path:
    dataset = Dataset(config.dataset)
    out = config.out_dir
    (out / "submissions").mkdir(parents=True, exist_ok=True)
    tokens = dataset.read("scenes", columns=["scene_token"]).column("scene_token").to_pylist()
    held = sorted(t for t, h in zip(tokens, heldout_mask(tokens, config.heldout)) if h)
    metrics = metrics_of(dataset)
    rows: list[Row] = []
    start = time.perf_counter()

    def score(name: str, path: Path, **extra) -> Row:
        averages = {}
        for metric in metrics:
            summary = evaluate.run(evaluate.EvaluateConfig(dataset.root, path, metric, out / "evaluations" / path.stem,
                                                           config.workers, progress=config.progress))
            averages[metric] = summary.scores.averages()
        return Row(name, averages, **extra)

    planners = {"(a) visual scorer, fixed α=0.5 N=64": dict(scorer=config.visual_scorer, alpha=FIXED[0], n=FIXED[1]),
                "(b) LLM scorer, fixed α=0.5 N=64": dict(scorer=config.scorer, alpha=FIXED[0], n=FIXED[1]),
                "(c) LLM scorer + adaptive scheduler": dict(scorer=config.scorer, scheduler=config.scheduler)}
    latency = {}
    for i, (name, options) in enumerate(planners.items()):
        path = out / "submissions" / f"plan_{'abc'[i]}.parquet"
        summary = plan.run(plan.PlanConfig(dataset.root, path, heldout=config.heldout, decoder=config.decoder,
                                           progress=config.progress, **options))
        latency[name] = summary.latency
        rows.append(score(name, path, mean_n=summary.mean_n, ms_per_scene=summary.latency["total"]))
    bounds = {"expert": baselines.expert_submission(dataset, held),
              "PDM-Closed": baselines.pdm_closed_submission(dataset, held),
              "constant velocity": baselines.constant_velocity_submission(dataset, held),
              "oracle best-of-pool (clear-decoder, all schemes)": baselines.oracle_submission(dataset, held, "clear-decoder")}
    for name, submission in bounds.items():
        path = out / "submissions" / f"{name.split(' ')[0].lower().replace('-', '_')}.parquet"
        write_submission(submission, path)
        rows.append(score(name, path, mean_n=2016.0 if name.startswith("oracle") else None))
    scheduler_dir = run_directory(dataset.root, "scheduler", config.scheduler)
    scheduler = json.loads((scheduler_dir / "metrics.json").read_text())
    figure = plot_rows(out / "ablation.png", rows, metrics[0])
    text = render(rows, metrics, latency, scheduler, scheduler_dir, len(held), time.perf_counter() - start, figure)
    atomic_write_bytes(out / "report.md", text.encode())
    write_json(out / "report.json", {"scenes": len(held), "rows": [r.__dict__ for r in rows], "latency_ms": latency,
                                     "scheduler": scheduler.get("heldout", {})})
    return out / "report.md"


def _cell(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def render(rows: list[Row], metrics: list[str], latency: dict, scheduler: dict, scheduler_dir: Path, scenes: int,
           seconds: float, figure: Path) -> str:
    lines = [f"# CLEAR ablation on {scenes} held-out scenes", "",
             "Every row is a submission of the same scenes scored by our exact NAVSIM scorer (`clear-data evaluate`); "
             "(a)–(c) are runs of `clear-data plan`. Scores × 100.", ""]
    for metric in metrics:
        names = [c for c, _ in COLUMNS[metric]]
        lines += [f"## {metric.upper()}", "", "| row | " + " | ".join(names) + " | mean N | ms/scene |",
                  "|---|" + "---|" * (len(names) + 2)]
        for r in rows:
            values = [_cell(r.averages[metric].get(col)) for _, col in COLUMNS[metric]]
            extra = [f"{r.mean_n:.0f}" if r.mean_n is not None else "", f"{r.ms_per_scene:.1f}" if r.ms_per_scene else ""]
            lines.append(f"| {r.name} | " + " | ".join(values + extra) + " |")
        score = {r.name[:3]: r.averages[metric]["score"] for r in rows if r.name.startswith("(")}
        if all(score.get(k) is not None for k in ("(a)", "(b)", "(c)")):
            lines += ["", f"Differences ({metric.upper()} × 100): (b) − (a) = {100 * (score['(b)'] - score['(a)']):+.2f}, "
                          f"(c) − (b) = {100 * (score['(c)'] - score['(b)']):+.2f}."]
        lines.append("")
    h = scheduler.get("heldout", {})
    if h:
        lines += ["## Scheduler (held-out scenes of its own run)", "",
                  f"k_opt top-1 accuracy {h.get('heldout_accuracy', float('nan')):.3f} vs majority class "
                  f"{h.get('heldout_majority_accuracy', float('nan')):.3f}; value of the chosen scheme "
                  f"{h.get('heldout_value', float('nan')):.4f} vs oracle k_opt {h.get('heldout_oracle_value', float('nan')):.4f}, "
                  f"best fixed {h.get('heldout_best_fixed_value', float('nan')):.4f}, majority "
                  f"{h.get('heldout_majority_value', float('nan')):.4f}; mean N {h.get('heldout_mean_n', float('nan')):.1f} "
                  f"(oracle {h.get('heldout_oracle_mean_n', float('nan')):.1f}). Confusion: "
                  f"`{scheduler_dir / 'k_opt_confusion.png'}`.", ""]
    lines += ["## Latency (ms per scene, CPU, batched; features and H_LLM read from their tables)", "",
              "| row | " + " | ".join(next(iter(latency.values())).keys()) + " |",
              "|---|" + "---|" * len(next(iter(latency.values())))]
    for name, stages in latency.items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in stages.values()) + " |")
    lines += ["", f"![ablation]({figure.name})", "", f"Report built in {seconds:.0f} s."]
    return "\n".join(lines) + "\n"


def plot_rows(path: Path, rows: list[Row], metric: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.name for r in rows]
    values = [100 * (r.averages[metric]["score"] or np.nan) for r in rows]
    fig, ax = plt.subplots(figsize=(8, 0.5 + 0.45 * len(rows)))
    colours = ["#4c72b0" if n.startswith("(") else "#999999" for n in names]
    ax.barh(range(len(rows)), values, color=colours)
    for i, v in enumerate(values):
        ax.text(v, i, f" {v:.1f}", va="center", fontsize=8)
    ax.set_yticks(range(len(rows)), names, fontsize=8)
    ax.invert_yaxis()
    finite = [v for v in values if np.isfinite(v)]
    ax.set_xlim(max(0.0, min(finite) - 10), 100)
    ax.set_xlabel(f"{metric.upper()} × 100 (held-out scenes)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

