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
from clear_data.qa.context import QaMaps, camera_index, log_observations, scene_history, scene_index
from clear_data.qa.facts import scene_facts
from clear_data.qa.generate import scene_qa
from clear_data.qa.prompt import scene_prompt
from clear_data.qa.recogdrive import ImportedRecord, MalformedRecord, QaImportError, iter_recogdrive, match_record, unmatched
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
    failures: list[SceneFailure]  # malformed lines, dropped turns, scenes without a prompt[, unmatched] (line order)
    records: int  # records that parsed
    matched: int  # … and matched a scene
    unmatched: int  # … and matched none (rows of failures only with list_unmatched)
    malformed: int
    scenes: int  # distinct scenes with rows
    dropped_turns: int = 0  # turns left out of matched records (a null answer), each a failures row


def import_qa_rows(dataset: Dataset, path: Path, shard: str, config: QaConfig,
                   progress: Callable[[int], None] = lambda n: None, list_unmatched: bool = False) -> ImportResult:
    """Rows of one ReCogDrive file matched to the dataset's scenes, each with its scene's prompt.

    The file is streamed; only the matched records are kept. Records of scenes the dataset does
    not hold (a subset of navtrain) are counted, and listed as failures rows with ``list_unmatched``.
    """
    path = Path(path)
    scenes = scene_index(dataset)
    cameras, history = camera_index(dataset), scene_history(dataset)
    matched: list[tuple[ImportedRecord, str]] = []
    errors: list[tuple[int, SceneFailure]] = []
    n_records = n_unmatched = n_bad = n_dropped = 0
    for record in iter_recogdrive(path):
        if isinstance(record, MalformedRecord):
            errors.append((record.line, SceneFailure(None, record)))
            n_bad += 1
            continue
        n_records += 1
        token = match_record(record, scenes, cameras, history)
        if token is None:
            n_unmatched += 1
            if list_unmatched:
                errors.append((record.line, SceneFailure(None, unmatched(record, path))))
            continue
        matched.append((record, token))
        for why in record.dropped:
            errors.append((record.line, SceneFailure(token, MalformedRecord(path, record.line, why))))
            n_dropped += 1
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
    return ImportResult(rows, failures, n_records, len(matched), n_unmatched, n_bad, len(kept), n_dropped)
