"""``clear-data report``: the paper's ablation (Table 3) measured on the test logs, as Markdown + PNG + JSON.

Rows, each a submission of every scene of the test logs scored by ``clear-data evaluate``'s code:

* (a) visual-feature scorer, the fixed scheme — ``plan --scorer <visual run> --alpha 0.5 --n 64``;
* (b) LLM scorer, the fixed scheme — ``plan --alpha 0.5 --n 64``;
* (c) LLM scorer + adaptive scheduler — ``plan``;
* bounds: the expert, PDM-Closed, constant velocity; the oracle of the pools each CLEAR row chose
  from (the best candidate of the fixed scheme's pool for (a) and (b), of the scheme the scheduler
  chose per scene for (c) — the planner ranks exactly those candidates, ``pipelines.plan``); and
  the oracle best-of-pool over every scheme (2,016 candidates on the default grid).

The fixed scheme is (α = 0.5, N = 64), the paper's, and must be a scheme of the pools' grid — the
one the scorer trained on and the scheduler can choose (the default grid holds it); on another
grid the report takes the grid's scheme nearest to it and says so.

Each row's headline has a 95% bootstrap interval by log (``clear_data.evaluation.bootstrap``:
test scenes of one log are not independent), and the paired differences (b) − (a) and (c) − (b)
have theirs, from the same draws. Columns NC, DAC, EP, C, TTC, PDMS (and the EPDMS columns when the
dataset has the v2 metric cache), plus mean N. ``report.md``, ``report.json`` and ``ablation.png``
depend only on the dataset and the runs (a rerun writes the same bytes); the planner's wall times
go to ``latency.md`` / ``latency.json`` beside them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from clear_data.errors import NoDataError
from clear_data.evaluation import baselines
from clear_data.evaluation.bootstrap import interval, log_draws, replicates
from clear_data.evaluation.submission import write_submission
from clear_data.splits import read_splits, scene_logs
from clear_data.tables import Dataset, atomic_write_bytes, write_json
from clear_models.scheduler.data import SchemeLabels, load_scheme_labels
from clear_models.train.checkpoint import run_directory
from pipelines import evaluate, plan

PAPER_FIXED = (0.5, 64)  # the paper's fixed scheme of rows (a) and (b)
ORACLE = "clear-decoder"  # whose pools the oracle rows pick from (the planner's own decoder)
COLUMNS = {"pdms": [("NC", "no_at_fault_collisions"), ("DAC", "drivable_area_compliance"), ("EP", "ego_progress"),
                    ("C", "comfort"), ("TTC", "time_to_collision_within_bound"), ("PDMS", "score")],
           "epdms": [("NC", "no_at_fault_collisions"), ("DAC", "drivable_area_compliance"),
                     ("DDC", "driving_direction_compliance"), ("TLC", "traffic_light_compliance"),
                     ("EP", "ego_progress"), ("TTC", "time_to_collision_within_bound"), ("LK", "lane_keeping"),
                     ("HC", "history_comfort"), ("EC", "two_frame_extended_comfort"), ("EPDMS", "score")]}
DIFFERENCES = (("(b)", "(a)"), ("(c)", "(b)"))


@dataclass(frozen=True)
class ReportConfig:
    dataset: Path
    out: Path | None = None
    role: str = "test"  # the logs the report measures (the splits table's test logs)
    decoder: str = "default"
    scheduler: str = "default"
    scorer: str = "default"  # the LLM scorer run
    visual_scorer: str = "visual"  # the scorer run trained on the visual features (row a)
    workers: int = 1
    bootstrap: int = 2000  # replicates of the by-log bootstrap
    seed: int = 0  # of the bootstrap draws
    progress: bool = True

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path(self.dataset) / "report"


@dataclass(frozen=True)
class Row:
    name: str
    averages: dict[str, dict[str, float | None]]  # metric → NAVSIM column → mean
    scores: dict[str, np.ndarray] = field(repr=False)  # metric → (M,) per-scene score, NaN where not scored
    mean_n: float | None = None
    ci95: dict[str, tuple[float, float]] = field(default_factory=dict)  # metric → headline interval (× 100)

    def record(self) -> dict:
        return {"name": self.name, "scenes": int(np.isfinite(self.scores["pdms"]).sum()), "averages": self.averages,
                "ci95": [round(v, 4) for v in self.ci95["pdms"]], "ci95_by_metric": {m: [round(v, 4) for v in ci]
                                                                               for m, ci in self.ci95.items()},
                "mean_n": self.mean_n}


def _ordering(rows: list[tuple[str, float | None]]) -> str:
    """'(c) > (b) = (a)': rows by score at the table's precision (0.1 PDMS), ties kept in row order."""
    ranked = sorted(rows, key=lambda r: -round(100 * (r[1] if r[1] is not None else -1), 1))
    out = ranked[0][0]
    for (_, before), (name, score) in zip(ranked, ranked[1:]):
        out += (" = " if round(100 * (before or -1), 1) == round(100 * (score or -1), 1) else " > ") + name
    return out


def metrics_of(dataset: Dataset) -> list[str]:
    return ["pdms"] + (["epdms"] if dataset.has_table("metric_cache_v2") else [])


def fixed_scheme(labels: SchemeLabels) -> tuple[float, int, bool]:
    """(α, N, is the paper's) of rows (a) and (b): (0.5, 64) when the pools' grid (``labels``' schemes) has it, else
    the grid's scheme nearest to it (N first, then α)."""
    grid = list(zip(labels.alphas.tolist(), labels.sizes.tolist()))
    if PAPER_FIXED in grid:
        return *PAPER_FIXED, True
    alpha, n = min(grid, key=lambda s: (abs(np.log(s[1] / PAPER_FIXED[1])), abs(s[0] - PAPER_FIXED[0])))
    return alpha, n, False


def run(config: ReportConfig) -> Path:
    dataset = Dataset(config.dataset)
    out = config.out_dir
    (out / "submissions").mkdir(parents=True, exist_ok=True)
    splits = read_splits(dataset)
    logs = splits.require(dataset.root, config.role)
    log_of = scene_logs(dataset)
    tokens = sorted(t for t, log in log_of.items() if log in set(logs))
    metrics = metrics_of(dataset)
    labels = load_scheme_labels(dataset, ORACLE)
    alpha, n, paper = fixed_scheme(labels)
    fixed = f"α={alpha:g} N={n}"

    def score(name: str, path: Path, **extra) -> Row:
        averages, per_scene = {}, {}
        for metric in metrics:
            summary = evaluate.run(evaluate.EvaluateConfig(dataset.root, path, metric, out / "evaluations" / path.stem,
                                                           config.workers, progress=config.progress))
            averages[metric] = summary.scores.averages()
            by_token = dict(zip(summary.scores.token, summary.scores.values["score"]))
            per_scene[metric] = np.array([by_token.get(t, np.nan) for t in tokens], np.float64)
        return Row(name, averages, per_scene, **extra)

    planners = {f"(a) visual scorer, fixed {fixed}": dict(scorer=config.visual_scorer, alpha=alpha, n=n),
                f"(b) LLM scorer, fixed {fixed}": dict(scorer=config.scorer, alpha=alpha, n=n),
                "(c) LLM scorer + adaptive scheduler": dict(scorer=config.scorer, scheduler=config.scheduler)}
    rows: list[Row] = []
    latency, plans = {}, {}
    for i, (name, options) in enumerate(planners.items()):
        path = out / "submissions" / f"plan_{'abc'[i]}.parquet"
        summary = plan.run(plan.PlanConfig(dataset.root, path, role=config.role, decoder=config.decoder,
                                           progress=config.progress, **options))
        latency[name], plans[name[:3]] = summary.latency, path
        rows.append(score(name, path, mean_n=summary.mean_n))
    chosen = pq.read_table(plan.sidecar(plans["(c)"], "plan"), columns=["scene_token", "scheme_id"])
    fixed_id = labels.scheme(alpha, n)
    bounds = {"expert": (baselines.expert_submission(dataset, tokens), None),
              "PDM-Closed": (baselines.pdm_closed_submission(dataset, tokens), None),
              "constant velocity": (baselines.constant_velocity_submission(dataset, tokens), None),
              f"oracle of (a), (b)'s pools ({fixed})": (
                  baselines.oracle_submission(dataset, tokens, ORACLE, schemes=dict.fromkeys(tokens, fixed_id)), float(n)),
              "oracle of (c)'s pools (the schemes it chose)": (baselines.oracle_submission(
                  dataset, tokens, ORACLE, schemes=dict(zip(*(chosen.column(c).to_pylist() for c in chosen.column_names)))),
                  rows[2].mean_n),
              f"oracle best-of-pool ({ORACLE}, all {labels.alphas.size} schemes)": (
                  baselines.oracle_submission(dataset, tokens, ORACLE), float(labels.sizes.sum()))}
    for i, (name, (submission, mean_n)) in enumerate(bounds.items()):
        path = out / "submissions" / f"bound_{i}_{name.split(' ')[0].lower().replace('-', '_')}.parquet"
        write_submission(submission, path)
        rows.append(score(name, path, mean_n=mean_n))

    codes, draws = log_draws(np.array([log_of[t] for t in tokens]), config.bootstrap, config.seed)
    samples = {(r.name, m): replicates(r.scores[m], codes, draws) for r in rows for m in metrics}
    rows = [Row(r.name, r.averages, r.scores, r.mean_n, {m: tuple(100 * v for v in interval(samples[r.name, m]))
                                                         for m in metrics}) for r in rows]
    differences = {m: {f"{a} − {b}": paired(_row(rows, a), _row(rows, b), m, samples) for a, b in DIFFERENCES}
                   for m in metrics}

    scheduler_dir = run_directory(dataset.root, "scheduler", config.scheduler)
    scheduler = json.loads((scheduler_dir / "metrics.json").read_text())
    plan_record = json.loads(plan.record_path(plans["(c)"]).read_text())
    figure = plot_rows(out / "ablation.png", rows, metrics[0])
    context = {"test_logs": logs, "scenes": len(tokens), "role": config.role, "shared": splits.shared,
               "in_sample_logs": plan_record["in_sample_logs"], "splits": splits.fingerprint,
               "fixed_scheme": {"alpha": alpha, "n": n, "paper": paper}, "bootstrap": {"samples": config.bootstrap,
                                                                                       "seed": config.seed, "unit": "log"}}
    atomic_write_bytes(out / "report.md", render(rows, metrics, differences, scheduler, scheduler_dir, context, figure).encode())
    write_json(out / "report.json", {**context, "rows": [r.record() for r in rows], "differences": differences,
                                     "upstream": plan_record["upstream"], "scheduler": scheduler.get("heldout", {})})
    write_latency(out, latency)
    return out / "report.md"


def _row(rows: list[Row], prefix: str) -> Row:
    return next(r for r in rows if r.name.startswith(prefix))


def paired(a: Row, b: Row, metric: str, samples: dict) -> dict:
    """Mean and 95% interval (× 100) of row ``a`` minus row ``b`` on ``metric``, from the same log draws."""
    mean = float(np.nanmean(a.scores[metric]) - np.nanmean(b.scores[metric]))
    return {"mean": round(100 * mean, 4),
            "ci95": [round(100 * v, 4) for v in interval(samples[a.name, metric] - samples[b.name, metric])]}


def _cell(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def render(rows: list[Row], metrics: list[str], differences: dict, scheduler: dict, scheduler_dir: Path, context: dict,
           figure: Path) -> str:
    logs, scenes = context["test_logs"], context["scenes"]
    lines = [f"# CLEAR ablation on the {context['role']} logs: {scenes} scenes of {len(logs)} logs", "",
             "Every row is a submission of the same scenes scored by our exact NAVSIM scorer (`clear-data evaluate`); "
             "(a)–(c) are runs of `clear-data plan`. Scores × 100; [lo, hi]: 95% bootstrap interval, resampling logs "
             f"({context['bootstrap']['samples']} draws).", ""]
    if not context["fixed_scheme"]["paper"]:
        fs = context["fixed_scheme"]
        lines += [f"The pools' grid has no (α = 0.5, N = 64): rows (a) and (b) use its nearest scheme (α = {fs['alpha']:g}, "
                  f"N = {fs['n']}).", ""]
    if context["shared"] or context["in_sample_logs"]:
        lines += [f"**Roles share logs in this split**: {len(context['in_sample_logs'])} of these logs trained a model; "
                  "the CLEAR rows are partly in-sample.", ""]
    for metric in metrics:
        names = [c for c, _ in COLUMNS[metric]]
        headline = names[-1]
        lines += [f"## {metric.upper()}", "", "| row | " + " | ".join(names) + f" | {headline} 95% CI | mean N |",
                  "|---|" + "---|" * (len(names) + 2)]
        for r in rows:
            values = [_cell(r.averages[metric].get(col)) for _, col in COLUMNS[metric]]
            lo, hi = r.ci95[metric]
            extra = [f"[{lo:.1f}, {hi:.1f}]", f"{r.mean_n:.0f}" if r.mean_n is not None else ""]
            lines.append(f"| {r.name} | " + " | ".join(values + extra) + " |")
        diffs = ", ".join(f"{k} = {v['mean']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}]"
                          for k, v in differences[metric].items())
        order = _ordering([(r.name[:3], r.averages[metric]["score"]) for r in rows if r.name.startswith("(")])
        lines += ["", f"Paired differences ({metric.upper()} × 100, same draws): {diffs}. Ordering: {order}.", ""]
    h = scheduler.get("heldout", {})
    if h:
        lines += ["## Scheduler (validation logs of its run)", "",
                  f"k_opt top-1 accuracy {h.get('heldout_accuracy', float('nan')):.3f} vs majority class "
                  f"{h.get('heldout_majority_accuracy', float('nan')):.3f}; value of the chosen scheme "
                  f"{h.get('heldout_value', float('nan')):.4f} vs oracle k_opt {h.get('heldout_oracle_value', float('nan')):.4f}, "
                  f"best fixed {h.get('heldout_best_fixed_value', float('nan')):.4f}, majority "
                  f"{h.get('heldout_majority_value', float('nan')):.4f}; mean N {h.get('heldout_mean_n', float('nan')):.1f} "
                  f"(oracle {h.get('heldout_oracle_mean_n', float('nan')):.1f}). Confusion: "
                  f"`{scheduler_dir / 'k_opt_confusion.png'}`.", ""]
    lines += [f"Test logs: {', '.join(logs)}.", "", f"![ablation]({figure.name})", "",
              "Planner latency: `latency.md`."]
    return "\n".join(lines) + "\n"


def write_latency(out: Path, latency: dict[str, dict[str, float]]) -> None:
    """The planner's ms per scene by stage (wall times: not part of the deterministic report)."""
    stages = list(next(iter(latency.values())))
    lines = ["# Planner latency (ms per scene, batched; features and H_LLM read from their tables)", "",
             "| row | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
    lines += [f"| {name} | " + " | ".join(f"{v:.2f}" for v in values.values()) + " |" for name, values in latency.items()]
    atomic_write_bytes(out / "latency.md", ("\n".join(lines) + "\n").encode())
    write_json(out / "latency.json", latency)


def plot_rows(path: Path, rows: list[Row], metric: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r.name for r in rows]
    values = np.array([100 * (r.averages[metric]["score"] or np.nan) for r in rows])
    lo = np.array([r.ci95[metric][0] for r in rows])
    hi = np.array([r.ci95[metric][1] for r in rows])
    fig, ax = plt.subplots(figsize=(8.5, 0.5 + 0.45 * len(rows)))
    colours = ["#4c72b0" if n.startswith("(") else "#dd8452" if n.startswith("oracle") else "#999999" for n in names]
    ax.barh(range(len(rows)), values, color=colours, xerr=np.stack([values - lo, hi - values]).clip(0), capsize=3)
    for i, v in enumerate(values):
        ax.text(v, i, f" {v:.1f}", va="center", fontsize=8)
    ax.set_yticks(range(len(rows)), names, fontsize=8)
    ax.invert_yaxis()
    finite = [v for v in lo if np.isfinite(v)]
    ax.set_xlim(max(0.0, min(finite, default=0.0) - 10), 100)
    ax.set_xlabel(f"{metric.upper()} × 100 on the test logs (bars: 95% bootstrap interval by log)")
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)
    if not path.is_file():
        raise NoDataError(f"{path}: figure not written")
    return path
