"""ReCogDrive-format QA files: JSONL (one record a line) or a JSON array, matched to scene tokens.

A record is ``{"id", "image", "conversations": [{"from": "human" | "gpt" | "system", "value"}, …]}``
as ReCogDrive's NAVSIM dataset generators write it (``navsim/planning/script/
run_generate_dataset*.py``): ``id`` is the running index of the sample, not a token; the
trajectory files add ``"token"`` (the NAVSIM scene token); the multi-QA pipeline files carry only
``image``, camera paths under ``sensor_blobs/<split>/`` (``<log>/CAM_F0/<name>.jpg``): one front
image (``single``), the six views of the current frame (``multi_view``), or — ``cam_type='cont'``
(``run_generate_dataset_pipeline.py``, ``cameras[i].cam_f0`` for i = 0…3) — the front images of the
scene's four history frames, oldest first. So a record is matched to a scene by, in order: its
``token``, its ``id`` when that is a string, the frame of its *last* image (the current frame in
every layout); every other image must be a camera of one of that scene's history frames, else
the record names no one scene and is unmatched.

Files are read as a stream: a JSONL file line by line (the released ReCogDrive file covers all
85,109 navtrain samples, 737 MB), a JSON array whole. Nothing is dropped silently: every line of
the file ends up as QA rows (one per human → gpt turn, text verbatim, ``<image>`` markers
included), as a :class:`MalformedRecord` naming ``file:line`` and what is wrong, or as an
:class:`UnmatchedRecord` (counted; listed on request). A turn whose text is not a string (a
``null`` answer) is dropped alone — the record's other turns are kept — and named with its line.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from clear_data.errors import ClearDataError, NoDataError

ROLES = ("human", "gpt", "system")


class QaImportError(ClearDataError):
    """A record of an imported QA file that did not become QA rows (names file and line)."""

    def __init__(self, path: Path, line: int, message: str):
        self.line = line
        super().__init__(f"{Path(path).name}:{line}: {message}")


class MalformedRecord(QaImportError):
    """The line is not JSON, or not a ReCogDrive record."""


class UnmatchedRecord(QaImportError):
    """The record names no scene of the dataset."""


@dataclass(frozen=True)
class ImportedRecord:
    line: int  # 1-based line where the record starts
    record_id: str | None  # the ``id`` field as text
    token: str | None  # the ``token`` field
    images: tuple[str, ...]
    system: str | None  # system turns, joined by a blank line
    turns: tuple[tuple[str, str], ...]  # (human, gpt) in conversation order
    dropped: tuple[str, ...] = ()  # the (human, gpt) pairs left out, each "conversations[i]: why"


def parse_record(obj, path: Path, line: int) -> ImportedRecord:
    """One decoded JSON value → a record, or a :class:`MalformedRecord` naming the field."""
    if not isinstance(obj, dict):
        raise MalformedRecord(path, line, f"expected a JSON object, got {type(obj).__name__}")
    conv = obj.get("conversations")
    if not isinstance(conv, list) or not conv:
        raise MalformedRecord(path, line, "field 'conversations' must be a non-empty list")
    system, talk = [], []
    for i, turn in enumerate(conv):
        if (not isinstance(turn, dict) or turn.get("from") not in ROLES
                or (turn["from"] == "system" and not isinstance(turn.get("value"), str))):
            raise MalformedRecord(path, line, f"conversations[{i}] must be {{\"from\": one of {list(ROLES)}, \"value\": a string}}")
        (system if turn["from"] == "system" else talk).append((i, turn["from"], turn.get("value")))
    for k, (i, role, _) in enumerate(talk):
        if role != ("human" if k % 2 == 0 else "gpt"):
            raise MalformedRecord(path, line, f"conversations[{i}] is a {role!r} turn where a "
                                  f"{'human' if k % 2 == 0 else 'gpt'!r} turn was expected (turns must alternate)")
    if len(talk) % 2:
        raise MalformedRecord(path, line, f"conversations[{talk[-1][0]}]: a 'human' turn without a 'gpt' reply")
    record_id = obj.get("id")
    if record_id is not None and not isinstance(record_id, (str, int)):
        raise MalformedRecord(path, line, "field 'id' must be a string or an integer")
    token = obj.get("token")
    if token is not None and not isinstance(token, str):
        raise MalformedRecord(path, line, "field 'token' must be a string")
    images = obj.get("image", [])
    images = [images] if isinstance(images, str) else images
    if not isinstance(images, list) or not all(isinstance(p, str) for p in images):
        raise MalformedRecord(path, line, "field 'image' must be a string or a list of strings")
    turns, dropped = [], []
    for k in range(0, len(talk), 2):
        bad = next((i for i, _, value in talk[k:k + 2] if not isinstance(value, str)), None)
        if bad is None:
            turns.append((talk[k][2], talk[k + 1][2]))
        else:
            dropped.append(f"conversations[{bad}]: 'value' must be a string, got {type(dict(conv[bad]).get('value')).__name__}"
                           f" (turn {k // 2} dropped)")
    if not turns:
        raise MalformedRecord(path, line, "no valid turn: " + "; ".join(dropped))
    return ImportedRecord(line, None if record_id is None else str(record_id), token, tuple(images),
                          "\n\n".join(v for _, _, v in system) or None, tuple(turns), tuple(dropped))


def _decode_array(text: str, path: Path) -> tuple[list[tuple[int, object]], list[MalformedRecord]]:
    """(line, value) of each element of a top-level JSON array; a syntax error ends the read, named."""
    decoder, out = json.JSONDecoder(), []
    pos, line = text.index("[") + 1, text.count("\n", 0, text.index("[")) + 1
    while True:
        start = pos
        while pos < len(text) and text[pos] in " \t\r\n":
            pos += 1
        line += text.count("\n", start, pos)
        if pos < len(text) and text[pos] == "]":
            return out, []
        try:
            value, end = decoder.raw_decode(text, pos)
        except json.JSONDecodeError as exc:
            return out, [MalformedRecord(path, exc.lineno, f"not valid JSON ({exc.msg}); "
                                         "the rest of the array was not read")]
        out.append((line, value))
        line += text.count("\n", pos, end)
        pos = end
        while pos < len(text) and text[pos] in " \t\r\n":
            line += text[pos] == "\n"
            pos += 1
        if pos < len(text) and text[pos] == ",":
            pos += 1
        elif not (pos < len(text) and text[pos] == "]"):
            return out, [MalformedRecord(path, line, "not valid JSON (expected ',' or ']' after an element); "
                                         "the rest of the array was not read")]


def _is_array(path: Path) -> bool:
    """A JSON array (``.json`` starting with ``[``) rather than JSONL: peeks at the first non-blank character."""
    if path.suffix == ".jsonl":
        return False
    with open(path, "rb") as f:
        while chunk := f.read(4096):
            stripped = chunk.lstrip()
            if stripped:
                return stripped[:1] == b"["
    return False


def _values(path: Path) -> Iterator[tuple[int, object] | MalformedRecord]:
    """(line, decoded value) of each record, or the error of a line that did not parse, in file order."""
    if _is_array(path):
        values, bad = _decode_array(path.read_text(encoding="utf-8"), path)
        yield from values
        yield from bad
        return
    with open(path, encoding="utf-8") as f:
        for n, raw in enumerate(f, 1):
            if not raw.strip():
                continue
            try:
                yield n, json.loads(raw)
            except json.JSONDecodeError as exc:
                yield MalformedRecord(path, n, f"not valid JSON ({exc.msg} at column {exc.colno})")


def iter_recogdrive(path: Path) -> Iterator[ImportedRecord | MalformedRecord]:
    """Records of a JSONL (streamed line by line) or JSON-array file, each line's error in its place."""
    path = Path(path)
    try:
        for item in _values(path):
            if isinstance(item, MalformedRecord):
                yield item
                continue
            try:
                yield parse_record(item[1], path, item[0])
            except MalformedRecord as exc:
                yield exc
    except (OSError, UnicodeDecodeError) as exc:
        raise NoDataError(f"--import {path}: {getattr(exc, 'strerror', None) or exc}") from None


def read_recogdrive(path: Path) -> tuple[list[ImportedRecord], list[MalformedRecord]]:
    """Records of a JSONL or JSON-array file, and one error per line that did not parse (blank lines skipped)."""
    records, bad = [], []
    for item in iter_recogdrive(path):
        (bad if isinstance(item, MalformedRecord) else records).append(item)
    return records, sorted(bad, key=lambda e: e.line)


def image_frame(image: str, cameras: dict[str, list[tuple[str, str]]]) -> str | None:
    """The frame token whose camera ``data_path`` is the tail of ``image``, or None."""
    image = image.replace("\\", "/")
    for data_path, frame in cameras.get(image.rsplit("/", 1)[-1], ()):
        if image == data_path or image.endswith("/" + data_path):
            return frame
    return None


def match_record(record: ImportedRecord, scenes, cameras: dict[str, list[tuple[str, str]]],
                 history: dict[str, frozenset[str]] | None = None) -> str | None:
    """The scene token a record belongs to (see the module docstring), or None.

    ``cameras``: image file name → [(data_path, frame token)] of every frame; ``history``: scene
    token → the tokens of its history frames (offsets −3 … 0), which every other image must name.
    """
    if record.token is not None and record.token in scenes:
        return record.token
    if record.record_id is not None and record.record_id in scenes:
        return record.record_id
    if not record.images:
        return None
    scene = image_frame(record.images[-1], cameras)  # the current frame in every generator layout
    if scene is None or scene not in scenes:
        return None
    frames = (history or {}).get(scene, frozenset([scene]))
    if any(image_frame(image, cameras) not in frames for image in record.images[:-1]):
        return None
    return scene


def unmatched(record: ImportedRecord, path: Path) -> UnmatchedRecord:
    image = f", image {record.images[0]!r}" if record.images else ""
    return UnmatchedRecord(path, record.line, f"record id {record.record_id!r} (token {record.token!r}{image}) "
                           "matches no scene of the dataset")
