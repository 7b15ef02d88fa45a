"""clear-data: turn NAVSIM driving logs into scored, queryable training tables for the CLEAR planner.

Each subcommand runs one stage of the pipeline over a dataset directory; `clear-data demo` runs
them all on a synthetic world. Every stage can be interrupted and rerun: finished shards are
kept, changed inputs are redone. Exit codes: 0 done, 1 some shards or scenes failed (see the
`failures` table), 2 refused input (a one-line error says why), 130/143 interrupted.
"""

from __future__ import annotations

import argparse
import sys

from clear_data import __version__
from clear_data.errors import ClearDataError, JobInterrupted
from pipelines.cli import data, evaluate, labels, models, planner, qa
from pipelines.cli.common import Help

SUBCOMMANDS = data.COMMANDS + models.COMMANDS + qa.COMMANDS + labels.COMMANDS + planner.COMMANDS + evaluate.COMMANDS  # each module's COMMANDS: functions adding one subparser each, in help order


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clear-data", description=__doc__, formatter_class=Help)
    parser.add_argument("--version", action="version", version=f"clear-data {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ClearDataError as exc:
        print(f"clear-data {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except JobInterrupted as exc:
        if exc.summary is not None:
            print(exc.summary.render(), file=sys.stderr)
        print(f"clear-data {args.command}: {exc}; finished shards are kept, rerun to complete", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"clear-data {args.command}: interrupted; rerun to complete", file=sys.stderr)
        return 130
