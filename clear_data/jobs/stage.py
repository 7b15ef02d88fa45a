"""A stage's facts: its name on disk, the tables it writes, the command that runs it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Stage:
    name: str  # marker folder, ``failures`` partition, manifest key
    tables: tuple[str, ...]  # every table its shards write (``failures`` included where it records them)
    command: str  # how a user runs it; named in "run … first" errors
