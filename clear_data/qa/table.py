"""Table ``qa`` ↔ rows: generated pairs (stage ``qa``, one shard per log) and imported ReCogDrive
turns (stage ``qa_import``, one shard per imported file), both with the scene's prompt."""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa
import pyarrow.compute as pc

from clear_data.errors import NoDataError, SchemaError
from clear_data.jobs.stage import Stage
from clear_data.qa.generate import QaPair
from clear_data.qa.prompt import PROMPT_VERSION
from clear_data.qa.recogdrive import ImportedRecord
from clear_data.tables import Dataset

TABLE = "qa"
STAGE = Stage("qa", (TABLE, "failures"), "clear-data qa")
IMPORT_STAGE = Stage("qa_import", (TABLE, "failures"), "clear-data qa --import FILE")
GENERATED, RECOGDRIVE = "generated", "recogdrive"
IMPORTED = "imported"  # qa_type of an imported turn


@dataclass(frozen=True)
class QaRow:
    scene_token: str
    log_name: str
    qa_id: str
    source: str  # generated | recogdrive
    qa_type: str  # a QA_TYPES entry, or "imported"
    turn: int
    prompt: str
    question: str
    answer: str
    answer_value: str | None = None
    answer_numbers: tuple[float, ...] = ()
    question_template: int | None = None
    answer_template: int | None = None
    seed: int | None = None
    record_id: str | None = None
    import_file: str | None = None
    import_line: int | None = None
    images: tuple[str, ...] = ()
    system: str | None = None


def generated_rows(pairs: list[QaPair], log_name: str, prompt: str, seed: int) -> list[QaRow]:
    return [QaRow(p.scene_token, log_name, f"{p.scene_token}/{p.qa_type}", GENERATED, p.qa_type, 0, prompt, p.question,
                  p.answer, p.answer_value, p.answer_numbers, p.question_template, p.answer_template, seed) for p in pairs]


def imported_rows(record: ImportedRecord, token: str, log_name: str, prompt: str, file_name: str, shard: str) -> list[QaRow]:
    return [QaRow(token, log_name, f"{shard}:{record.line}:{k}", RECOGDRIVE, IMPORTED, k, prompt, q, a,
                  record_id=record.record_id, import_file=file_name, import_line=record.line, images=record.images,
                  system=record.system) for k, (q, a) in enumerate(record.turns)]


def qa_table(rows: list[QaRow]) -> pa.Table:
    """Rows of one ``qa`` shard file (without the split partition column), in the order given."""
    def col(name: str, dtype: pa.DataType) -> pa.Array:
        return pa.array([getattr(r, name) for r in rows], dtype)

    return pa.table({
        "scene_token": col("scene_token", pa.string()),
        "log_name": col("log_name", pa.string()),
        "qa_id": col("qa_id", pa.string()),
        "source": col("source", pa.string()),
        "qa_type": col("qa_type", pa.string()),
        "turn": col("turn", pa.int64()),
        "prompt": col("prompt", pa.string()),
        "prompt_version": pa.array([PROMPT_VERSION] * len(rows), pa.int64()),
        "question": col("question", pa.string()),
        "answer": col("answer", pa.string()),
        "answer_value": col("answer_value", pa.string()),
        "answer_numbers": pa.array([list(r.answer_numbers) for r in rows], pa.list_(pa.float64())),
        "question_template": col("question_template", pa.int64()),
        "answer_template": col("answer_template", pa.int64()),
        "seed": col("seed", pa.int64()),
        "record_id": col("record_id", pa.string()),
        "import_file": col("import_file", pa.string()),
        "import_line": col("import_line", pa.int64()),
        "images": pa.array([list(r.images) for r in rows], pa.list_(pa.string())),
        "system": col("system", pa.string()),
    })


def scene_prompts(dataset: Dataset) -> dict[str, str]:
    """scene token → its prompt, from the generated ``qa`` rows (what ``llm_features`` feeds the LLM).

    Refused when no ``qa`` rows exist or they were written with another prompt layout.
    """
    if not dataset.has_table(TABLE):
        raise NoDataError(f"{dataset.root}: no qa table; run `{STAGE.command}` first")
    table = dataset.read(TABLE, columns=["scene_token", "prompt", "prompt_version", "source"])
    table = table.filter(pc.equal(table.column("source"), GENERATED))
    versions = set(table.column("prompt_version").to_pylist())
    if versions - {PROMPT_VERSION}:
        raise SchemaError(f"{dataset.root}: qa prompts have layout {sorted(versions)}, code writes {PROMPT_VERSION}; "
                          f"rerun `{STAGE.command}`")
    return dict(zip(table.column("scene_token").to_pylist(), table.column("prompt").to_pylist()))
