"""The QA command: grounded driving QA pairs per scene, ReCogDrive QA import."""

from __future__ import annotations

from pathlib import Path

from pipelines.cli.common import dataset_arg, parser, workers_arg


def _add_qa(sub):
    p = parser(sub, "qa", "grounded driving QA per scene (+ ReCogDrive QA import) → table qa",
               description="Grounded driving QA per scene → table qa: scene, signal, lead_vehicle, vru, influential, "
                           "maneuver, stop_go, plan; each row holds the scene prompt, the question, the answer and its\n"
                           "grounded answer_value / answer_numbers. --import adds ReCogDrive JSON/JSONL QA matched to "
                           "scene tokens (streamed); malformed lines and dropped turns go to failures (stage qa_import),\n"
                           "records of scenes the dataset does not hold are counted (--list-unmatched: listed there too).")
    dataset_arg(p)
    p.add_argument("--import", dest="imports", action="extend", nargs="+", type=Path, default=None, metavar="FILE",
                   help="ReCogDrive-format QA files (.jsonl, or .json holding an array): --import A B or --import A --import B")
    p.add_argument("--list-unmatched", action="store_true",
                   help="also list each imported record that matches no scene as a failures row (default: counted only)")
    p.add_argument("--seed", type=int, default=0, help="seeds the phrasing drawn per scene and question type")
    workers_arg(p)
    p.add_argument("--templates", type=Path, default=None, metavar="FILE.toml",
                   help="phrasings (default: pipelines/configs/qa.toml)")
    p.set_defaults(func=_qa)


def _qa(args) -> int:
    from pipelines.qa import QaJobConfig, run

    summary = run(QaJobConfig(args.dataset, tuple(args.imports or ()), args.seed, args.workers, args.templates,
                              list_unmatched=args.list_unmatched))
    print(summary.render())
    return summary.exit_code


COMMANDS = (_add_qa,)
