"""Completion markers: what a finished shard wrote and the inputs it was built from.

A stage writes one shard per unit of work (a log, a map location, the whole dataset) and, once
every file of it is in place, a marker ``DATASET/_markers/<stage>/<shard>.json``. The marker
lists the files (rows, bytes, sha256) and the shard's **inputs**, each by digest:

* ``<stage>/<shard>``: an upstream shard, by its marker's content digest;
* ``file:<path>``: an input file (a log pickle, a map GeoPackage), by sha256;
* ``config`` and ``code``: the stage's configuration and the toolkit version.

A stage redoes a shard whenever the inputs it would record now differ from the marker's; when a
redone shard's content changes, every shard that recorded it as an input is *retracted* (files
and marker removed, to be rebuilt by its own stage), so a dataset never mixes two inputs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from clear_data import __version__

MARKERS_DIR = "_markers"


@dataclass(frozen=True)
class ShardFile:
    table: str
    path: str  # relative to the dataset root
    rows: int
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Marker:
    stage: str
    shard: str
    files: tuple[ShardFile, ...]
    inputs: dict[str, str]  # input name → digest (see the module docstring)
    extra: dict = field(default_factory=dict)  # stage-specific facts (map location, counts, …)
    code: str = __version__

    @property
    def key(self) -> str:
        return upstream_key(self.stage, self.shard)

    @property
    def digest(self) -> str:
        """The shard's content identity: what a downstream shard records as its input."""
        listing = "\n".join(f"{f.path}\t{f.sha256}" for f in sorted(self.files, key=lambda f: f.path))
        return hashlib.sha256(listing.encode()).hexdigest()

    def to_json(self) -> dict:
        out = asdict(self)
        out["files"] = [asdict(f) for f in self.files]
        return out

    @classmethod
    def from_json(cls, raw: dict) -> "Marker":
        return cls(raw["stage"], raw["shard"], tuple(ShardFile(**f) for f in raw["files"]), dict(raw["inputs"]),
                   dict(raw.get("extra", {})), raw.get("code", ""))

    def upstream(self) -> list[tuple[str, str]]:
        """(stage, shard) of every upstream shard this one was built from."""
        return [tuple(k.split("/", 1)) for k in self.inputs if "/" in k and not k.startswith("file:")]


def upstream_key(stage: str, shard: str) -> str:
    return f"{stage}/{shard}"


def marker_path(root: Path, stage: str, shard: str) -> Path:
    return Path(root) / MARKERS_DIR / stage / f"{shard}.json"


def read_marker(path: Path) -> Marker | None:
    try:
        return Marker.from_json(json.loads(Path(path).read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None  # absent or torn: the shard is not complete
