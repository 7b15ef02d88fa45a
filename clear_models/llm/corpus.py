"""The QA corpus the LLM trains on: ``qa`` rows of the cognitive logs (training) and of the validation logs
(held-out figures), by ``clear_data.splits``; every QA row of a scene goes where its log goes.
Generated rows train and evaluate; imported ReCogDrive turns
(no grounded value) train only, when asked. Each row's prompt is the stored scene prompt seen
through a :class:`~clear_data.qa.prompt.PromptView`. Rows are in ``qa_id`` order: the same table
gives the same corpus.

The majority-answer baseline of a question type is its most frequent ``answer_value`` among the
*training* rows (ties: the smaller value), the answer a model that ignores the scene would give.

**Class balance.** Some grounded answers are rare (a road user near the path: about one scene in
six), and a small model trained on the natural mix learns to always give the common one — on
held-out scenes it then only ties the majority baseline. :func:`balance_repeats` repeats the
training rows of a rare ``answer_value`` within its question type each epoch (``floor`` / share
times, rounded, at most ``max_repeat``), so that answer makes up about ``floor`` of that type's
rows. Only the training rows are repeated; the held-out questions and the majority baseline keep
the natural mix. ``plan`` (a continuous answer, nearly every value distinct) is never repeated.

**Question-type weight.** ``type_repeats`` repeats every training row of a type (both answers
alike, on top of the balance): a type's share of the loss, without changing its answer mix. With
shared prompts (``task.QaBatches``) a repeat costs only its question and answer tokens.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import pyarrow.compute as pc

from clear_data.errors import NoDataError
from clear_data.qa import QA_TYPES, scene_prompts
from clear_data.qa.prompt import PromptView, view_prompt
from clear_data.qa.table import GENERATED, TABLE
from clear_data.tables import Dataset

_COLUMNS = ["qa_id", "scene_token", "log_name", "source", "qa_type", "prompt", "question", "answer", "answer_value"]


@dataclass(frozen=True)
class QaItem:
    qa_id: str
    scene_token: str
    qa_type: str  # a QA_TYPES entry, or "imported"
    prompt: str  # as the view shows it
    question: str
    answer: str
    answer_value: str | None  # grounded value (None for imported turns)


@dataclass(frozen=True)
class QaCorpus:
    train: tuple[QaItem, ...]
    heldout: tuple[QaItem, ...]  # generated rows of the held-out scenes
    majority: dict[str, str]  # question type → majority answer_value of the training rows
    train_scenes: int
    heldout_scenes: int

    def counts(self) -> dict[str, int]:
        return {"train_rows": len(self.train), "heldout_rows": len(self.heldout), "train_scenes": self.train_scenes,
                "heldout_scenes": self.heldout_scenes}


def majority_answers(items) -> dict[str, str]:
    counts: dict[str, Counter] = {}
    for item in items:
        if item.answer_value is not None:
            counts.setdefault(item.qa_type, Counter())[item.answer_value] += 1
    return {t: min(c.items(), key=lambda kv: (-kv[1], kv[0]))[0] for t, c in sorted(counts.items())}


def balance_repeats(items: Sequence[QaItem], floor: float, max_repeat: int,
                    type_repeats: Mapping[str, int] | None = None) -> list[int]:
    """Times each item is seen per epoch (see the module docstring): 1 unless its ``answer_value`` is rarer than
    ``floor`` within its question type (``floor`` 0 turns balancing off), times its type's ``type_repeats``."""
    counts: dict[str, Counter] = {}
    for item in items:
        if floor > 0 and item.answer_value is not None and item.qa_type != "plan":
            counts.setdefault(item.qa_type, Counter())[item.answer_value] += 1
    repeat = {(t, v): min(max_repeat, max(1, round(floor * sum(c.values()) / n)))
              for t, c in counts.items() for v, n in c.items()}
    weight = type_repeats or {}
    return [repeat.get((it.qa_type, it.answer_value), 1) * weight.get(it.qa_type, 1) for it in items]


def load_qa_corpus(dataset: Dataset, view: PromptView, train_logs: list[str], validation_logs: list[str],
                   imported: bool = True, max_train_scenes: int = 0) -> QaCorpus:
    """The corpus (see the module docstring); ``max_train_scenes`` > 0 keeps only the first that many training
    scenes (token order) — a quick run's knob, the held-out scenes stay whole."""
    scene_prompts(dataset)  # refuses a missing table or another prompt layout, with the command to run
    table = dataset.read(TABLE, columns=_COLUMNS)
    if not imported:
        table = table.filter(pc.equal(table.column("source"), GENERATED))
    rows = sorted(table.to_pylist(), key=lambda r: r["qa_id"])
    train_logs, validation_logs = set(train_logs), set(validation_logs)
    train_tokens = sorted({r["scene_token"] for r in rows if r["log_name"] in train_logs})
    held_tokens = {r["scene_token"] for r in rows if r["log_name"] in validation_logs}
    keep = set(train_tokens[:max_train_scenes] if max_train_scenes > 0 else train_tokens)
    views: dict[str, str] = {}
    train, heldout = [], []
    for r in rows:
        prompt = views.get(r["prompt"])
        if prompt is None:
            prompt = views[r["prompt"]] = view_prompt(r["prompt"], view)
        item = QaItem(r["qa_id"], r["scene_token"], r["qa_type"], prompt, r["question"], r["answer"], r["answer_value"])
        if r["scene_token"] in keep:
            train.append(item)
        if r["scene_token"] in held_tokens and r["source"] == GENERATED and r["qa_type"] in QA_TYPES:
            heldout.append(item)
    if not train or not heldout:
        raise NoDataError(f"{dataset.root}: {len(train)} QA rows of {len(train_tokens)} cognitive-log scenes and "
                          f"{len(heldout)} of {len(held_tokens)} validation-log scenes; need both")
    return QaCorpus(tuple(train), tuple(heldout), majority_answers(train), len(keep), len(held_tokens))
