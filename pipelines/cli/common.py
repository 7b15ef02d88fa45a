"""Argument helpers every command module shares."""

from __future__ import annotations

import argparse
from pathlib import Path


class Help(argparse.RawDescriptionHelpFormatter):
    """Show each option's default (when it has one), keep the description's line breaks."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and action.nargs != 0 and not action.required and "%(default)" not in text:
            text += " (default: %(default)s)"
        return text


def parser(sub, name: str, help: str, description: str | None = None) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, description=description or help, formatter_class=Help)


def dataset_arg(p, help: str = "dataset directory (written by `clear-data ingest`)") -> None:
    p.add_argument("--dataset", type=Path, required=True, help=help)


def workers_arg(p) -> None:
    p.add_argument("--workers", type=int, default=1, help="worker processes (one shard each at a time)")


def device_args(p, what: str = "the networks") -> None:
    """``--device`` / ``--dtype`` of every command that runs a network (clear_models.device)."""
    p.add_argument("--device", default=None, metavar="cpu|cuda|cuda:N",
                   help=f"where {what} run (default cpu; cuda without a GPU is refused)")
    p.add_argument("--dtype", default=None, choices=("float32", "bfloat16"),
                   help="float32 (default; bit-deterministic on CPU) or bfloat16 autocast")


def placement(args):
    """The checked Placement of ``--device`` / ``--dtype`` (a one-line error, exit 2, for a missing GPU)."""
    from clear_models.device import Placement

    return Placement(args.device or "cpu", args.dtype or "float32")


def metric_arg(p, default: str, choices: tuple[str, ...] = ("pdms", "epdms")) -> None:
    p.add_argument("--metric", default=default, metavar="|".join(choices),
                   help="pdms: NAVSIM v1.1 PDMS; epdms: NAVSIM v2 one-stage EPDMS (aliases navsim_v1, navsim_v2)"
                        + ("; both: the two" if "both" in choices else ""))
