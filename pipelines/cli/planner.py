"""The planner commands: plan (a submission from the trained networks) and report (the ablation table)."""

from __future__ import annotations

from pathlib import Path

from pipelines.cli.common import dataset_arg, device_args, parser, placement, workers_arg


def _add_plan(sub):
    p = parser(sub, "plan", "the CLEAR planner per scene → a submission (token → 8 poses) + plan and latency tables",
               description="features → H_LLM → scheduler (α, N) → decoder → scorer → one trajectory per scene. "
                           "--alpha/--n fix the scheme (no scheduler); --scorer picks the scorer run (a visual one gives "
                           "ablation row a). Plans the test logs unless --role says otherwise; refuses runs trained under another "
                           "split or on another decoder. Writes FILE, FILE.plan.parquet, FILE.latency.parquet, FILE.run.json.")
    dataset_arg(p)
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the submission parquet (schema submission)")
    p.add_argument("--split", default=None, help="only this NAVSIM split's scenes")
    p.add_argument("--role", default="test", help="only the logs of this role of the splits table (clear-data split); "
                                                  "'all': every log")
    p.add_argument("--decoder", default="default", help="decoder run (name under models/decoder/ or a directory)")
    p.add_argument("--scheduler", default="default", help="scheduler run (name or directory)")
    p.add_argument("--scorer", default="default", help="scorer run (name or directory)")
    p.add_argument("--alpha", type=float, default=None, help="fixed α (with --n): no scheduler")
    p.add_argument("--n", type=int, default=None, help="fixed N (with --alpha)")
    p.add_argument("--seed", type=int, default=0, help="seed of the decoder's noise per scene")
    p.add_argument("--batch-size", type=int, default=64, help="scenes per forward pass")
    device_args(p, "the scheduler, decoder and scorer")
    p.set_defaults(func=_plan)


def _plan(args) -> int:
    from pipelines.plan import PlanConfig, run

    role = None if args.role == "all" else args.role
    where = placement(args)
    summary = run(PlanConfig(args.dataset, args.out, args.split, role, args.decoder, args.scheduler, args.scorer,
                             args.alpha, args.n, args.seed, args.batch_size, where.device, where.dtype))
    print(summary.render())
    return 0


def _add_report(sub):
    p = parser(sub, "report", "the paper's ablation rows (a)–(c) and bounds on the test logs → report.md + PNG",
               description="Runs `plan` three ways (visual scorer fixed; LLM scorer fixed; LLM scorer + scheduler), "
                           "builds the expert, PDM-Closed, constant-velocity and oracle submissions (per row: the best of "
                           "the pools it chose from; and best-of-pool over every scheme), scores all with `evaluate` "
                           "(pdms, and epdms when the v2 metric cache exists) on the test logs, with 95% bootstrap "
                           "intervals by log, and writes DATASET/report/report.md, ablation.png, report.json, latency.md.")
    dataset_arg(p)
    p.add_argument("--out", type=Path, default=None, help="report folder (default DATASET/report)")
    p.add_argument("--role", default="test", help="the logs to measure: this role of the splits table")
    p.add_argument("--decoder", default="default", help="decoder run")
    p.add_argument("--scheduler", default="default", help="scheduler run")
    p.add_argument("--scorer", default="default", help="the LLM scorer run (rows b, c)")
    p.add_argument("--visual-scorer", default="visual", help="the scorer run trained on the visual features (row a)")
    workers_arg(p)
    p.set_defaults(func=_report)


def _report(args) -> int:
    from pipelines.report import ReportConfig, run

    path = run(ReportConfig(args.dataset, args.out, args.role, args.decoder, args.scheduler, args.scorer,
                            args.visual_scorer, args.workers))
    print(f"report: {path}\n  {path.read_text().splitlines()[0]}; figure {path.parent / 'ablation.png'}")
    return 0


COMMANDS = (_add_plan, _add_report)
