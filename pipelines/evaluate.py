"""``clear-data evaluate``: score a submission (one trajectory per scene) as NAVSIM's evaluation does.

The plan: read and check the submission (``submission`` table or NAVSIM pickle) and that every
token is a scene of the dataset — a bad file is one named error before any work; score it with
``clear-data score``'s machinery (``pipelines.score.score_in_dataset``: metric cache built as
needed, the PDM-Closed pairing, v2's human filter and EC against the submission's own trajectory
of the preceding scene); write, in ``--out``:

* ``<metric>.csv`` — NAVSIM's per-token CSV for that metric version plus its averages row
  (``clear_data.evaluation.results``);
* ``<metric>_scores.parquet`` — the full scores table (``schemas/scores_<metric>.toml``: provenance,
  errors);
* ``<metric>_summary.json`` — the averages, the headline score, counts, failed tokens and the
  sha256 of the two files above; written last, so a summary always describes complete files.

Every file goes through a temporary name and a rename. ``--export-submission PATH`` also writes
the submission as NAVSIM's leaderboard pickle (``clear_data.evaluation.navsim_pickle``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from clear_data.errors import ConfigError, NoDataError
from clear_data.evaluation.navsim_pickle import FORMS, LAYOUTS, SubmissionMeta, write_navsim_submission
from clear_data.evaluation.results import TokenScores, token_scores
from clear_data.evaluation.submission import Submission, check_known, read_submission
from clear_data.pdm.versions import metric_version
from clear_data.tables import Dataset, atomic_write_bytes, sha256_file, write_json, write_parquet
from pipelines import score

EVALUATIONS_DIR = "evaluations"  # default --out: DATASET/evaluations/<submission stem>/


@dataclass(frozen=True)
class EvaluateConfig:
    dataset: Path
    submission: Path
    metric: str = "pdms"
    out: Path | None = None  # default: DATASET/evaluations/<submission stem>/
    workers: int = 1
    export_submission: Path | None = None  # NAVSIM leaderboard pickle
    export_form: str = "navsim"  # navsim: Trajectory objects; plain: dicts (loads without navsim)
    export_only: bool = False  # write the export, score nothing
    meta: SubmissionMeta = field(default_factory=SubmissionMeta)
    export_format: str = "navsim-v1"  # navsim-v1: {…, predictions}; navsim-v2: {…, first/second_stage_predictions}
    progress: bool = True

    def __post_init__(self) -> None:
        metric_version(self.metric)
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.export_form not in FORMS:
            raise ConfigError(f"--export-form must be one of {FORMS}, got {self.export_form!r}")
        if self.export_format not in LAYOUTS:
            raise ConfigError(f"--format must be one of {LAYOUTS}, got {self.export_format!r}")
        if self.export_only and self.export_submission is None:
            raise ConfigError("--export-only needs --export-submission PATH")

    @property
    def out_dir(self) -> Path:
        return Path(self.out) if self.out is not None else Path(self.dataset) / EVALUATIONS_DIR / Path(self.submission).stem


@dataclass(frozen=True)
class EvaluateSummary:
    config: EvaluateConfig
    submission: Submission
    dataset_scenes: int  # scenes in the dataset
    scores: TokenScores | None  # None with --export-only
    files: dict[str, Path]
    seconds: float

    @property
    def exit_code(self) -> int:
        return 0 if self.scores is None or self.scores.valid.all() else 1

    def render(self) -> str:
        c, n = self.config, len(self.submission)
        lines = []
        if self.scores is not None:
            version, s = metric_version(c.metric), self.scores
            headline = f"{s.score:.4f}" if s.score is not None else "n/a"
            lines.append(f"evaluate: {n} tokens, {int(s.valid.sum())} scored, {c.metric} {headline} ({version.label}) in "
                         f"{self.seconds:.1f} s ({n / max(self.seconds, 1e-9):.1f} scenes/s) → {self.files['csv']}")
            averages = s.averages()
            lines.append("  averages: " + ", ".join(f"{ours} {averages[navsim]:.4f}" if averages[navsim] is not None
                                                    else f"{ours} n/a" for ours, navsim in s.report.columns))
            if not s.valid.all():
                token, error = next(iter(s.errors.items()))
                lines.append(f"  {int((~s.valid).sum())} tokens not scored (valid False, NaN scores), e.g. {token}: {error}")
        else:
            lines.append(f"evaluate: {n} tokens checked, not scored (--export-only)")
        if n < self.dataset_scenes:
            lines.append(f"  {self.dataset_scenes - n} of the dataset's {self.dataset_scenes} scenes are not in the submission")
        if "export" in self.files:
            lines.append(f"  NAVSIM submission pickle ({c.export_format}, {c.export_form} form, {n} tokens) → "
                         f"{self.files['export']}")
            if c.meta.missing:
                lines.append(f"  note: the leaderboard requires {', '.join(c.meta.missing)} (--team-name, --authors, …)")
        return "\n".join(lines)


def summary_record(config: EvaluateConfig, scores: TokenScores, dataset_scenes: int, files: dict[str, Path]) -> dict:
    """The ``<metric>_summary.json`` content: deterministic (no timings), files with their sha256."""
    version = metric_version(config.metric)
    return {
        "metric": version.name,
        "label": version.label,
        "navsim_script": scores.report.script,
        "dataset": str(config.dataset),
        "submission": str(config.submission),
        "tokens": len(scores.token),
        "valid": int(scores.valid.sum()),
        "dataset_scenes": dataset_scenes,
        "not_submitted": dataset_scenes - len(scores.token),
        "score": scores.score,
        "averages": scores.averages(),
        "columns": {navsim: ours for ours, navsim in scores.report.columns},
        "human_filter": version.human_filter,
        "extended_comfort": "the submission's trajectory of the preceding scene (<= 0.55 s)" if version.extended_comfort else None,
        "failed": [{"token": t, "error": e} for t, e in sorted(scores.errors.items())],
        "files": {k: {"path": p.name, "sha256": sha256_file(p)} for k, p in files.items()},
    }


def run(config: EvaluateConfig) -> EvaluateSummary:
    start = time.perf_counter()
    version = metric_version(config.metric)
    submission = read_submission(config.submission)
    dataset = Dataset(config.dataset)
    if not dataset.has_table("scenes"):
        raise NoDataError(f"{config.dataset}: no scenes table (run `clear-data ingest` first)")
    known = set(dataset.read("scenes", columns=["scene_token"]).column("scene_token").to_pylist())
    check_known(submission, known, str(config.dataset))
    files: dict[str, Path] = {}
    scores = None
    if not config.export_only:
        out = config.out_dir
        paths = {"scores": out / f"{version.name}_scores.parquet", "csv": out / f"{version.name}.csv"}
        score_config = score.ScoreConfig(config.submission, paths["scores"], dataset=dataset.root, workers=config.workers,
                                         metric=version.name, human_filter=True,
                                         ec_pairs="same-id" if version.extended_comfort else None, progress=config.progress)
        table = score.score_in_dataset(submission.candidates(), dataset, score_config, str(config.submission))
        scores = token_scores(version, table)
        write_parquet(table, paths["scores"])
        atomic_write_bytes(paths["csv"], scores.csv())
        write_json(out / f"{version.name}_summary.json", summary_record(config, scores, len(known), paths))
        files = dict(paths, summary=out / f"{version.name}_summary.json")
    if config.export_submission is not None:
        write_navsim_submission(config.export_submission, submission, config.meta, config.export_form, config.export_format)
        files["export"] = Path(config.export_submission)
    return EvaluateSummary(config, submission, len(known), scores, files, time.perf_counter() - start)
