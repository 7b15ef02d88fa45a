"""What a reader looks at after the LLM trains: held-out exact match per question type beside the
majority-answer baseline (``qa_accuracy.png``; the plan's tick adds its final-pose hit rate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from clear_models.llm.evaluate import HIT_M, TypeReport

ACCURACY_PNG = "qa_accuracy.png"


def _tick(r: TypeReport) -> str:
    text = f"{r.qa_type}\n(n={r.questions}, ppl {r.perplexity:.2f})"
    if r.plan_hit is not None:  # exact match is degenerate for a plan: show the final-pose hit rate too
        text += f"\nfinal pose ≤ {HIT_M:g} m:\n{r.plan_hit:.2f} vs {r.majority_plan_hit:.2f}"
    return text


def plot_accuracy(run_dir: Path, reports: dict[str, TypeReport], title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(reports)
    x = np.arange(len(names))
    model = [reports[n].exact for n in names]
    base = [reports[n].majority for n in names]
    fig, ax = plt.subplots(figsize=(1.2 + 1.0 * len(names), 3.8))
    ax.bar(x - 0.2, model, 0.4, label="fine-tuned model (greedy, exact match)")
    ax.bar(x + 0.2, base, 0.4, label="majority answer of the training split", color="0.7")
    for i, n in enumerate(names):
        ax.text(x[i] - 0.2, model[i] + 0.01, f"{model[i]:.2f}", ha="center", fontsize=7)
        ax.text(x[i] + 0.2, base[i] + 0.01, f"{base[i]:.2f}", ha="center", fontsize=7)
    ax.set_xticks(x, [_tick(reports[n]) for n in names], fontsize=7)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel("held-out accuracy")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper center", ncol=2)
    fig.tight_layout()
    path = Path(run_dir) / ACCURACY_PNG
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
