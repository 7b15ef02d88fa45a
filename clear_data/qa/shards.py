"""The rows of one shard of each QA stage: a log's generated pairs, an imported file's turns.

Both return the rows plus the failures that explain whatever did not become a row, so the job
commits the two together and nothing goes missing without a named reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from clear_data.errors import ClearDataError
from clear_data.jobs.failures import SceneFailure
from clear_data.qa.config import QaConfig
from clear_data.qa.context import QaMaps, camera_index, log_observations, scene_index
from clear_data.qa.facts import scene_facts
from clear_data.qa.generate import scene_qa
from clear_data.qa.prompt import scene_prompt
from clear_data.qa.recogdrive import ImportedRecord, QaImportError, match_record, read_recogdrive, unmatched
from clear_data.qa.table import QaRow, generated_rows, imported_rows
from clear_data.qa.templates import Templates
from clear_data.tables import Dataset


def log_qa_rows(dataset: Dataset, split: str, log: str, templates: Templates, config: QaConfig, seed: int,
                progress: Callable[[int], None] = lambda n: None) -> tuple[list[QaRow], list[SceneFailure], int]:
    """Generated rows of every scene of a log (token order), the scenes that failed, and the scene count."""
    maps = QaMaps(dataset)
    rows, failures, scenes = [], [], 0
    for obs in log_observations(dataset, split, log):
        try:
            qmap = maps.get(obs.map_location)
            facts = scene_facts(obs, qmap, config)
            rows += generated_rows(scene_qa(facts, templates, seed), obs.log_name, scene_prompt(obs, qmap, config), seed)
            scenes += 1
        except ClearDataError as exc:  # e.g. a map location not ingested: this scene fails, the log goes on
            failures.append(SceneFailure(obs.token, exc))
        progress(1)
    return rows, failures, scenes


@dataclass(frozen=True)
class ImportResult:
    rows: dict[str, list[QaRow]]  # split → rows in file order
    failures: list[SceneFailure]  # malformed lines, unmatched records, scenes without a prompt (line order)
    records: int  # records that parsed
    matched: int  # … and matched a scene
    unmatched: int
    malformed: int
    scenes: int  # distinct scenes with rows


def import_qa_rows(dataset: Dataset, path: Path, shard: str, config: QaConfig,
                   progress: Callable[[int], None] = lambda n: None) -> ImportResult:
    """Rows of one ReCogDrive file matched to the dataset's scenes, each with its scene's prompt."""
    path = Path(path)
    records, bad = read_recogdrive(path)
    scenes = scene_index(dataset)
    cameras = camera_index(dataset, scenes)
    matched: list[tuple[ImportedRecord, str]] = []
    errors: list[tuple[int, SceneFailure]] = [(e.line, SceneFailure(None, e)) for e in bad]
    n_unmatched = 0
    for record in records:
        token = match_record(record, scenes, cameras)
        if token is None:
            errors.append((record.line, SceneFailure(None, unmatched(record, path))))
            n_unmatched += 1
        else:
            matched.append((record, token))
    by_log: dict[tuple[str, str], set[str]] = {}
    for _, token in matched:
        by_log.setdefault(scenes[token], set()).add(token)
    prompts: dict[str, str] = {}
    problems: dict[str, ClearDataError] = {}
    maps = QaMaps(dataset)
    for (split, log), tokens in sorted(by_log.items()):
        for obs in log_observations(dataset, split, log, tokens):
            try:
                prompts[obs.token] = scene_prompt(obs, maps.get(obs.map_location), config)
            except ClearDataError as exc:
                problems[obs.token] = exc
    rows: dict[str, list[QaRow]] = {}
    kept = set()
    for record, token in matched:
        split, log = scenes[token]
        if token not in prompts:
            why = problems.get(token, "its scene could not be read")
            errors.append((record.line, SceneFailure(token, QaImportError(path, record.line, f"scene {token}: {why}"))))
        else:
            rows.setdefault(split, []).extend(imported_rows(record, token, log, prompts[token], path.name, shard))
            kept.add(token)
        progress(1)
    failures = [f for _, f in sorted(errors, key=lambda e: e[0])]
    return ImportResult(rows, failures, len(records), len(matched), n_unmatched, len(bad), len(kept))
