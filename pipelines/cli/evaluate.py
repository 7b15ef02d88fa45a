"""The evaluate command: score a submission with NAVSIM's PDMS / EPDMS, write NAVSIM's CSV, export the leaderboard pickle."""

from __future__ import annotations

from pathlib import Path

from pipelines.cli.common import dataset_arg, metric_arg, parser, workers_arg


def _add_evaluate(sub):
    p = parser(sub, "evaluate", "score a submission (one trajectory per scene) as NAVSIM does → per-token CSV + averages",
               description="Score a submission (one trajectory per scene token) with our exact NAVSIM PDMS (v1.1) or EPDMS\n"
                           "(v2 one-stage: human filter on, EC against the submission's own preceding scene) and write, in\n"
                           "--out: <metric>.csv (the columns NAVSIM's run_pdm_score writes, last row the averages),\n"
                           "<metric>_scores.parquet (schemas/scores_<metric>.toml) and <metric>_summary.json (written last).\n"
                           "--submission: a submission table (schemas/submission.toml: scene_token, poses 8 x [x, y, heading],\n"
                           "ego rear-axle frame, t = 0.5 .. 4 s) or a NAVSIM submission pickle.\n"
                           "--export-submission PATH writes NAVSIM's leaderboard pickle (run_create_submission_pickle.py; --format navsim-v2:\n"
                           "the v2 two-stage layout).")
    dataset_arg(p)
    p.add_argument("--submission", type=Path, required=True, help="submission table (.parquet) or NAVSIM submission pickle")
    metric_arg(p, "pdms")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: DATASET/evaluations/<submission stem>/)")
    workers_arg(p)
    p.add_argument("--export-submission", type=Path, default=None, metavar="PATH",
                   help="also write the submission as NAVSIM's leaderboard pickle {team_name, …, predictions: [{token: …}]}")
    p.add_argument("--export-form", choices=("navsim", "plain"), default="navsim",
                   help="navsim: navsim Trajectory objects (what the leaderboard loads; needs navsim to unpickle); plain: "
                        "{poses, trajectory_sampling} dicts (pickle + numpy only)")
    p.add_argument("--format", dest="export_format", choices=("navsim-v1", "navsim-v2"), default="navsim-v1",
                   help="the export's layout: navsim-v1 = {team fields, predictions: [{token: Trajectory}]} (v1.1); "
                        "navsim-v2 = {team fields, first_stage_predictions: [{…}], second_stage_predictions: [{}]} (v2)")
    p.add_argument("--export-only", action="store_true", help="check the submission and write the export; score nothing")
    for name in ("team-name", "authors", "email", "institution", "country"):
        p.add_argument(f"--{name}", default="", help=f"export: the leaderboard's {name.replace('-', '_')} field")
    p.set_defaults(func=_evaluate)


def _evaluate(args) -> int:
    from clear_data.evaluation.navsim_pickle import SubmissionMeta
    from pipelines.evaluate import EvaluateConfig, run

    meta = SubmissionMeta(args.team_name, args.authors, args.email, args.institution, args.country)
    summary = run(EvaluateConfig(args.dataset, args.submission, args.metric, args.out, args.workers, args.export_submission,
                                 args.export_form, args.export_only, meta, args.export_format))
    print(summary.render())
    return summary.exit_code


COMMANDS = (_add_evaluate,)
