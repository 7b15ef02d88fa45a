"""``clear-data split``: assign every ingested log a role (``clear_data.splits``) → table ``splits``.

Settings: ``pipelines/configs/splits.toml``, a ``--config`` TOML layered over it, then ``--seed``.
The shard's inputs are the settings, the set of ingested logs (names) and — when ``[sql]`` assigns
roles — the scenes those queries read; a rerun with the same inputs does nothing. A new split has a
new fingerprint: models trained under the old one are refused by ``plan`` until retrained.
"""

from __future__ import annotations

import tomllib
from collections import Counter
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.splits import ROLES, SPLIT, RoleRules, Splits, assign_roles, read_splits
from clear_data.splits.roles import LIST, SQL
from clear_data.splits.table import SHARD, TABLE, splits_table
from clear_data.tables import Dataset, digest_json, load_schema
from clear_data.tables.sql import select_scenes


@dataclass(frozen=True)
class SplitConfig:
    dataset: Path
    config: Path | None = None  # a TOML layered over pipelines/configs/splits.toml
    seed: int | None = None  # overrides the file's seed

    def settings(self) -> dict:
        raw = tomllib.loads(resources.files("pipelines").joinpath("configs/splits.toml").read_text())
        if self.config is not None:
            try:
                user = tomllib.loads(Path(self.config).read_text())
            except (OSError, tomllib.TOMLDecodeError) as exc:
                raise ConfigError(f"--config {self.config}: {exc}") from None
            unknown = sorted(set(user) - set(raw))
            if unknown:
                raise ConfigError(f"--config {self.config}: unknown keys {unknown}; known {sorted(raw)}")
            for key, value in user.items():
                raw[key] = {**raw[key], **value} if isinstance(value, dict) and key == "fractions" else value
        if self.seed is not None:
            raw["seed"] = self.seed
        return raw


@dataclass(frozen=True)
class SplitSummary:
    splits: Splits
    scenes: dict[str, int]  # role → scenes
    skipped: bool

    def render(self) -> str:
        head = "split: unchanged for these inputs" if self.skipped else "split: wrote table splits"
        lines = [f"{head} (fingerprint {self.splits.fingerprint[:12]}…)"]
        lines += [f"  {role:<12} {len(self.splits.roles[role]):>5} logs {self.scenes[role]:>7} scenes" for role in ROLES]
        if self.splits.shared:
            lines.append("  roles share logs (allow_shared): figures measured under this split are partly in-sample")
        return "\n".join(lines)


def rules_of(dataset: Dataset, settings: dict) -> tuple[RoleRules, dict[str, str]]:
    """The assignment rules, [sql] resolved to logs; also the upstream inputs the queries read."""
    explicit = {role: tuple(logs) for role, logs in settings.get("logs", {}).items()}
    by = dict.fromkeys(explicit, LIST)
    upstream: dict[str, str] = {}
    for role, where in settings.get("sql", {}).items():
        if role in explicit:
            raise ConfigError(f"split: role {role} is given by both [logs] and [sql]; keep one")
        explicit[role], by[role] = tuple(select_scenes(dataset, where, flag=f"[sql] {role}")), SQL
        for log in explicit[role]:
            upstream.update(dataset.upstream(INGEST.name, log, INGEST.command))
    rules = RoleRules({k: float(v) for k, v in settings["fractions"].items()}, explicit, by, int(settings["seed"]),
                      bool(settings["allow_shared"]))
    return rules, upstream


def run(config: SplitConfig) -> SplitSummary:
    dataset = Dataset(config.dataset)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    settings = config.settings()
    rules, upstream = rules_of(dataset, settings)
    inputs = {"config": digest_json({**settings, "schema": load_schema(TABLE).version}), "logs": digest_json(sorted(logs)),
              "code": __version__, **upstream}
    scenes = Counter(dataset.read("scenes", columns=["log_name"]).column("log_name").to_pylist())
    skipped = dataset.is_current(SPLIT.name, SHARD, inputs)
    if not skipped:
        assignment = assign_roles(logs, rules)
        writer = dataset.begin(SPLIT.name, SHARD)
        writer.write(TABLE, splits_table(assignment, scenes), name=SHARD)
        writer.commit(inputs, {"roles": {r: len(v) for r, v in assignment.items()}})
        dataset.update_manifest(SPLIT.name, {"settings": settings})
    splits = read_splits(dataset)
    return SplitSummary(splits, {r: sum(scenes[log] for log in splits.roles[r]) for r in ROLES}, skipped)
