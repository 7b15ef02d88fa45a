"""QA stage: grounded driving QA pairs per scene → table ``qa`` (stage ``qa``, one shard per log),
and ReCogDrive QA files imported next to them (stage ``qa_import``, one shard per file).

Inputs of a log's shard: its ingest shard, its map location's shard, the templates (by content),
the seed, the fact thresholds and the prompt version; any change redoes it, the same inputs give
the same bytes. An import shard (``import-<file name>``) reads the file (by content) and every
ingest and map shard (a record may match any scene, and its rows carry the scene prompt), so a
re-ingest retracts it like any dependent: rerun with ``--import`` to restore it. Importing a file
of the same name again replaces its shard. Scenes that fail go to ``failures`` (stage ``qa``);
malformed lines and unmatched records of an import go to ``failures`` (stage ``qa_import``,
``scene_token`` null, the error naming ``file:line``); either makes the exit code 1.
"""

from __future__ import annotations

import re
import tomllib
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pyarrow.compute as pc

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import JobSummary, ShardResult, failures_table, plan_inputs, run_shards
from clear_data.maps.stage import INGEST_MAPS
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.qa import PROMPT_VERSION, QaConfig, Templates, load_templates, qa_table
from clear_data.qa.shards import import_qa_rows, log_qa_rows
from clear_data.qa.table import GENERATED, IMPORT_STAGE, STAGE, TABLE
from clear_data.tables import Dataset, digest_json, sha256_file

DEFAULT_TEMPLATES = Path(__file__).parent / "configs" / "qa.toml"


@dataclass(frozen=True)
class QaJobConfig:
    dataset: Path
    imports: tuple[Path, ...] = ()  # ReCogDrive JSON / JSONL files
    seed: int = 0
    workers: int = 1
    templates: Path | None = None  # phrasings TOML (None: pipelines/configs/qa.toml)
    facts: QaConfig = field(default_factory=QaConfig)
    progress: bool = True
    logs: frozenset[str] | None = None  # only these log shards (None = all)
    list_unmatched: bool = False  # imports: unmatched records as failures rows too (else counted only)

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed!r}")
        names = [Path(p).name for p in self.imports]
        if len(set(names)) != len(names):
            raise ConfigError(f"--import: two files share a name ({sorted(n for n in names if names.count(n) > 1)[0]}); "
                              "an import shard is named after its file")
        for path in self.imports:
            if not Path(path).is_file():
                raise NoDataError(f"--import {path}: no such file")


def read_templates(path: Path | None) -> Templates:
    """The phrasings TOML (the job reads it; the library only sees the parsed dict)."""
    path = Path(path) if path is not None else DEFAULT_TEMPLATES
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"--templates {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--templates {path}: not valid TOML ({exc})") from None
    try:
        return load_templates(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def import_shard(path: Path) -> str:
    return "import-" + re.sub(r"[^A-Za-z0-9._-]", "_", Path(path).name)


@dataclass(frozen=True)
class ImportReport:
    file: str
    status: str  # done | skipped | failed
    records: int = 0
    matched: int = 0
    unmatched: int = 0
    malformed: int = 0
    rows: int = 0
    scenes: int = 0
    errors: tuple[str, ...] = ()  # the first failures rows
    dropped_turns: int = 0


@dataclass(frozen=True)
class QaSummary:
    jobs: JobSummary
    imports: JobSummary | None
    scenes: int  # scenes with generated rows (all selected logs)
    rows: int
    failed_scenes: int
    majority: dict[str, tuple[str, float, int]]  # type → (majority answer_value, its share, distinct values)
    reports: tuple[ImportReport, ...] = ()

    @property
    def failed(self):
        return self.jobs.failed + (self.imports.failed if self.imports else [])

    @property
    def exit_code(self) -> int:
        bad_imports = any(r.malformed or r.dropped_turns or r.status == "failed" or (r.records and not r.matched)
                          for r in self.reports)  # unmatched records alone are a subset import, not an error
        return 1 if self.failed or self.failed_scenes or bad_imports else 0

    def render(self) -> str:
        lines = [self.jobs.render([TABLE, "failures"]),
                 f"qa: {self.rows} generated pairs for {self.scenes} scenes"
                 + (f"; {self.failed_scenes} scenes failed (table failures, stage {STAGE.name})" if self.failed_scenes else "")]
        for qa_type, (value, share, distinct) in self.majority.items():
            shown = value if len(value) <= 40 else value[:37] + "..."
            lines.append(f"  {qa_type:<13} {distinct:>4} distinct answers, majority {shown!r} {100 * share:.1f}%")
        if self.imports is not None:
            lines.append(self.imports.render([TABLE, "failures"]))
        for r in self.reports:
            if r.status == "failed":
                continue
            lines.append(f"import {r.file}: {r.records} records → {r.rows} rows for {r.scenes} scenes; "
                         f"{r.unmatched} records of scenes not in the dataset, {r.malformed} malformed, "
                         f"{r.dropped_turns} turns dropped (table failures, stage {IMPORT_STAGE.name})")
            if r.records and not r.matched:
                lines.append(f"  no record of {r.file} matched a scene of the dataset")
            lines += [f"  {e}" for e in r.errors]
        return "\n".join(lines)


def qa_log(shard: str, root: Path, split: str, templates: Templates, facts: QaConfig, seed: int, inputs: dict,
           progress) -> ShardResult:
    """Generated QA of one log's scenes, committed with its marker."""
    dataset = Dataset(root)
    rows, failures, scenes = log_qa_rows(dataset, split, shard, templates, facts, seed, progress)
    writer = dataset.begin(STAGE.name, shard)
    writer.write(TABLE, qa_table(rows), {"split": split})
    writer.write("failures", failures_table(shard, failures), {"stage": STAGE.name})
    writer.commit(inputs, {"scenes": scenes, "failed": len(failures), "rows": len(rows)})
    return ShardResult(shard, "done", rows={TABLE: len(rows), "failures": len(failures)}, extra={"scenes": scenes})


def qa_import(shard: str, root: Path, path: Path, facts: QaConfig, inputs: dict, progress,
              list_unmatched: bool = False) -> ShardResult:
    """One imported file: its rows (per split) and failures, committed with its marker."""
    dataset = Dataset(root)
    result = import_qa_rows(dataset, path, shard, facts, progress, list_unmatched)
    writer = dataset.begin(IMPORT_STAGE.name, shard)
    for split in sorted(result.rows):
        writer.write(TABLE, qa_table(result.rows[split]), {"split": split})
    writer.write("failures", failures_table(shard, result.failures), {"stage": IMPORT_STAGE.name})
    rows = sum(len(v) for v in result.rows.values())
    extra = {"file": str(path), "records": result.records, "matched": result.matched, "unmatched": result.unmatched,
             "malformed": result.malformed, "rows": rows, "scenes": result.scenes, "dropped_turns": result.dropped_turns}
    writer.commit(inputs, extra)
    return ShardResult(shard, "done", rows={TABLE: rows, "failures": len(result.failures)}, extra=extra)


def _log_dispatch(shard, root, logs, templates, facts, seed, inputs, progress):
    return qa_log(shard, root, logs[shard][0], templates, facts, seed, inputs[shard], progress)


def _import_dispatch(shard, root, paths, facts, inputs, list_unmatched, progress):
    return qa_import(shard, root, paths[shard], facts, inputs[shard], progress, list_unmatched)


def _settings(facts: QaConfig, **more) -> str:
    return digest_json({"facts": asdict(facts), "prompt_version": PROMPT_VERSION, **more})


def _majority(dataset: Dataset, shards: list[str], logs: dict) -> tuple[int, int, dict]:
    counts: dict[str, Counter] = {}
    scenes = rows = 0
    for shard in shards:
        marker = dataset.marker(STAGE.name, shard)
        if marker is None:
            continue
        scenes += marker.extra.get("scenes", 0)
        table = dataset.read_shard(TABLE, shard, {"split": logs[shard][0]}, columns=["qa_type", "answer_value", "source"])
        table = table.filter(pc.equal(table.column("source"), GENERATED))
        rows += table.num_rows
        for qa_type, value in zip(table.column("qa_type").to_pylist(), table.column("answer_value").to_pylist()):
            counts.setdefault(qa_type, Counter())[value] += 1
    majority = {}
    for qa_type, c in counts.items():
        value, n = min(c.items(), key=lambda kv: (-kv[1], kv[0]))
        majority[qa_type] = (value, n / sum(c.values()), len(c))
    return scenes, rows, majority


def _report(dataset: Dataset, shard: str, path: Path, result: ShardResult | None) -> ImportReport:
    marker = dataset.marker(IMPORT_STAGE.name, shard)
    if marker is None:
        return ImportReport(path.name, "failed")
    e = marker.extra
    failures = dataset.read_shard("failures", shard, {"stage": IMPORT_STAGE.name}, columns=["error"])
    errors = failures.column("error").to_pylist()
    shown = tuple(errors[:5]) + ((f"… and {len(errors) - 5} more",) if len(errors) > 5 else ())
    return ImportReport(path.name, result.status if result else "skipped", e["records"], e["matched"], e["unmatched"],
                        e["malformed"], e["rows"], e["scenes"], shown, e.get("dropped_turns", 0))


def run(config: QaJobConfig) -> QaSummary:
    dataset = Dataset(config.dataset)
    templates = read_templates(config.templates)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    shards = sorted(s for s in logs if config.logs is None or s in config.logs)
    settings = _settings(config.facts, templates=templates.digest, seed=config.seed)
    inputs, blocked = plan_inputs(shards, lambda s: {
        **dataset.upstream(INGEST.name, s, INGEST.command),
        **dataset.upstream(INGEST_MAPS.name, logs[s][1], INGEST_MAPS.command),
        "config": settings, "code": __version__})
    weights = {s: dataset.marker(INGEST.name, s).extra.get("scenes", 1) for s in shards}
    jobs = run_shards(STAGE.name, _log_dispatch, shards, dataset.root, logs, templates, config.facts, config.seed, inputs,
                      workers=config.workers, unit="scene", weights=weights, progress=config.progress, blocked=blocked,
                      complete=lambda s: dataset.is_current(STAGE.name, s, inputs[s]))
    dataset.update_manifest(STAGE.name, {"seed": config.seed, "templates": templates.digest, "prompt_version": PROMPT_VERSION,
                                         "facts": asdict(config.facts), "failed": {r.shard: r.error for r in jobs.failed}})
    imports, reports = None, ()
    if config.imports:
        paths = {import_shard(p): Path(p) for p in config.imports}

        def every() -> dict[str, str]:  # a record may match any scene: every ingest and map shard
            out: dict[str, str] = {}
            for log, (_, location) in sorted(logs.items()):
                out.update(dataset.upstream(INGEST.name, log, INGEST.command))
                out.update(dataset.upstream(INGEST_MAPS.name, location, INGEST_MAPS.command))
            return out

        import_inputs, import_blocked = plan_inputs(list(paths), lambda s: {
            "file": sha256_file(paths[s]), **every(), "config": _settings(config.facts, list_unmatched=config.list_unmatched),
            "code": __version__})
        imports = run_shards(IMPORT_STAGE.name, _import_dispatch, list(paths), dataset.root, paths, config.facts,
                             import_inputs, config.list_unmatched, workers=min(config.workers, len(paths)), unit="record",
                             progress=config.progress, blocked=import_blocked,
                             complete=lambda s: dataset.is_current(IMPORT_STAGE.name, s, import_inputs[s]))
        by_shard = {r.shard: r for r in imports.results}
        reports = tuple(_report(dataset, s, p, by_shard.get(s)) for s, p in paths.items())
        dataset.update_manifest(IMPORT_STAGE.name, {"files": {s: str(p) for s, p in paths.items()},
                                                    "failed": {r.shard: r.error for r in imports.failed}})
    scenes, rows, majority = _majority(dataset, shards, logs)
    failed_scenes = sum(dataset.marker(STAGE.name, s).extra.get("failed", 0) for s in shards
                        if dataset.marker(STAGE.name, s) is not None)
    return QaSummary(jobs, imports, scenes, rows, failed_scenes, majority, reports)
