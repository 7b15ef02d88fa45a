"""Full fine-tuning of the cognition LLM with the shared loop: QA batches, the answer-only loss,
held-out QA metrics, the export.

**Loss.** Causal-LM cross-entropy on the answer tokens only (the answer and its closing
``<|im_end|>``; every prompt token is masked, :func:`~clear_models.llm.sequences.encode_example`),
averaged over the answer tokens of the batch. The LM head runs only at the positions that
predict an answer token (``logits_to_keep`` with a boolean mask), which gives the same loss as
transformers' ``labels=`` path without projecting every prompt position onto the vocabulary.

**Batches: padding, not packing** (why: :mod:`~clear_models.llm.sequences`). A batch holds
``batch_size`` *units*: with ``share_prompt`` a unit is a scene — every training pair of one
prompt, its repeats included, encoded after one shared prompt (``collate_shared``); without it (or
for a model with linear-attention layers, :func:`~clear_models.llm.evaluate.shares_prompts`) a
unit is one QA pair. Each epoch the units are sorted by length bucket (``bucket_tokens`` wide; a
seeded random key orders the units inside a bucket, so batches differ from epoch to epoch), cut
into batches, and the batches shuffled — a batch is padded only to its own longest unit, a few
tokens. Under DDP rank r takes every world-size-th batch; every rank runs the same number of
steps. The position (epoch, batches consumed) is the resume state.

All parameters train (full fine-tuning); nothing in the loss is random, so ``generator`` is None.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
import torch.nn.functional as F

from clear_data.errors import ShapeError
from clear_data.qa import PROMPT_VERSION, Templates
from clear_data.tables import write_json
from clear_models.llm.config import LlmConfig
from clear_models.llm.corpus import QaCorpus, QaItem, balance_repeats
from clear_models.llm.evaluate import (
    TypeReport,
    answer_logits,
    answer_nll,
    eval_subset,
    flat_metrics,
    greedy_answers,
    score,
    shares_prompts,
)
from clear_models.llm.model import describe, model_hash, save_model
from clear_models.llm.sequences import Example, collate, collate_shared, encode_examples, first_answer
from clear_models.llm.tokenizer import SYSTEM, chat_completion, chat_prefix, special_ids
from clear_models.train.distributed import Processes

LLM_FILE = "llm.json"  # beside the exported weights: hash, settings, prompt view


class QaBatches:
    """Length-bucketed, padded batches of units of encoded examples (see the module docstring)."""

    def __init__(self, examples: list[Example], batch_size: int, seed: int, pad_id: int, rank: int = 0,
                 world_size: int = 1, bucket_tokens: int = 8, units: list[list[int]] | None = None):
        self.examples, self.batch_size, self.seed, self.pad_id = examples, int(batch_size), int(seed), pad_id
        self.rank, self.world_size, self.bucket = rank, world_size, int(bucket_tokens)
        self.shared = units is not None  # units of several examples share their prompt
        self.units = units if units is not None else [[i] for i in range(len(examples))]
        self.lengths = np.array([max(len(examples[i]) for i in u) for u in self.units], dtype=np.int64)
        self.epoch, self.consumed = 0, 0

    def __len__(self) -> int:
        return math.ceil(len(self.units) / self.batch_size) // self.world_size

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch, self.consumed = int(epoch), 0

    def plan(self) -> list[np.ndarray]:
        """This rank's batches (example indices) of the current epoch, in order."""
        rng = np.random.default_rng([self.seed, self.epoch])
        order = np.lexsort((rng.random(len(self.lengths)), self.lengths // self.bucket))
        batches = [order[i:i + self.batch_size] for i in range(0, len(order), self.batch_size)]
        batches = [batches[i] for i in rng.permutation(len(batches))]
        return batches[self.rank::self.world_size][:len(self)]

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        for index in self.plan()[self.consumed:]:
            units = [[self.examples[i] for i in self.units[u]] for u in index]
            yield (collate_shared(units, self.pad_id) if self.shared
                   else collate([u[0] for u in units], self.pad_id))

    def record(self, batch) -> None:
        self.consumed += 1

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "consumed": self.consumed, "seed": self.seed, "world_size": self.world_size,
                "examples": len(self.examples), "units": len(self.units)}

    def load_state_dict(self, state: dict) -> None:
        saved = (state["seed"], state["world_size"], state["examples"], state.get("units", state["examples"]))
        if saved != (self.seed, self.world_size, len(self.examples), len(self.units)):
            raise ShapeError(f"QaBatches: cannot resume a seed / world / examples / units {saved} state with "
                             f"{(self.seed, self.world_size, len(self.examples), len(self.units))}")
        self.epoch, self.consumed = int(state["epoch"]), int(state["consumed"])


def prompt_units(examples: list[Example], prompts: list[str]) -> list[list[int]] | None:
    """The examples of each prompt, in first-appearance order; a truncated example (its prompt cut from the
    front) stands alone. None when some example keeps fewer than two prompt tokens: nothing to share."""
    if any(first_answer(e) < 2 for e in examples):
        return None
    units: dict[str, list[int]] = {}
    for i, (e, prompt) in enumerate(zip(examples, prompts)):
        units.setdefault(f"#{i}" if e.truncated else prompt, []).append(i)
    return list(units.values())


def encode(tokenizer, items: list[QaItem], config: LlmConfig) -> list[Example]:
    return encode_examples(tokenizer, [it.prompt for it in items], [it.question for it in items],
                           [it.answer for it in items], config.max_length, SYSTEM if config.system else None,
                           config.no_think)


class LlmTask:
    name = "llm"

    def __init__(self, model, tokenizer, corpus: QaCorpus, templates: Templates, config: LlmConfig, seed: int,
                 origin: dict):
        self.model, self.tokenizer, self.corpus, self.templates = model, tokenizer, corpus, templates
        self.config, self.seed, self.origin = config, seed, origin  # origin: {"preset": …} or {"base": …, "hash": …}
        self.generator = None
        ids = special_ids(tokenizer)
        self.pad_id, self.eos_id = ids["pad"], ids["eos"]
        encoded = encode(tokenizer, list(corpus.train), config)
        repeats = balance_repeats(corpus.train, config.balance_floor, config.balance_max_repeat, dict(config.type_repeats))
        seen = [i for i, r in enumerate(repeats) for _ in range(r)]  # rare answers repeated (corpus.py)
        self.examples = [encoded[i] for i in seen]
        shared = config.share_prompt and shares_prompts(model)
        self.units = prompt_units(self.examples, [corpus.train[i].prompt for i in seen]) if shared else None
        self.eval_items = eval_subset(corpus.heldout, config.eval_per_type, seed)
        self.eval_examples = encode(tokenizer, self.eval_items, config)
        longest: dict[str, int] = {}
        for it, ex in zip(corpus.train, encoded):
            longest[it.qa_type] = max(longest.get(it.qa_type, 0), sum(1 for v in ex.labels if v >= 0))
        self.max_new_tokens = {t: n + 8 for t, n in longest.items()}  # the longest training answer + a margin
        self.last_reports: dict[str, TypeReport] | None = None
        self.last_samples: list[dict] = []

    # -- the loop's protocol ------------------------------------------------------------------------
    def batches(self, processes: Processes, batch_size: int) -> QaBatches:
        return QaBatches(self.examples, batch_size, self.seed, self.pad_id, processes.rank, processes.world_size,
                         self.config.bucket_tokens, self.units)

    def loss(self, model, batch) -> tuple[torch.Tensor, dict[str, float]]:
        logits, targets, _ = answer_logits(model, batch)  # (N, V), (N,)
        return F.cross_entropy(logits, targets), {}

    def prompt_ids(self, item: QaItem) -> list[int]:
        text = chat_prefix(item.prompt, item.question, SYSTEM if self.config.system else None, self.config.no_think)
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        return ids[-(self.config.max_length - self.max_new_tokens.get(item.qa_type, 64)):]

    def evaluate(self, model) -> dict[str, float]:
        nll, count = answer_nll(model, self.eval_examples, self.pad_id, self.config.eval_batch_size)
        answers = [""] * len(self.eval_items)
        for qa_type, max_new in self.max_new_tokens.items():
            rows = [i for i, it in enumerate(self.eval_items) if it.qa_type == qa_type]
            if not rows:
                continue
            texts = greedy_answers(model, self.tokenizer, [self.prompt_ids(self.eval_items[i]) for i in rows], max_new,
                                   self.config.eval_batch_size, self.pad_id, self.eos_id)
            for i, text in zip(rows, texts):
                answers[i] = text
        self.last_reports = score(self.eval_items, answers, nll, count, self.corpus.majority, self.templates)
        self.last_samples = [{"qa_type": it.qa_type, "qa_id": it.qa_id, "question": it.question, "reference": it.answer,
                              "answer": answers[i]}
                             for i, it in enumerate(self.eval_items) if i == 0 or it.qa_type != self.eval_items[i - 1].qa_type]
        return flat_metrics(self.last_reports, nll, count)

    def export(self, run_dir: Path) -> None:
        """The fine-tuned model and its tokenizer as one directory ``load_base`` reads (the run directory),
        and ``llm.json``: the model hash, where it started from, the settings (prompt view, system turn)."""
        exported = self.model
        if self.config.export_dtype != "float32":  # a copy: the trained float32 weights stay as they are
            import copy

            exported = copy.deepcopy(self.model).to(dtype=getattr(torch, self.config.export_dtype))
        save_model(exported, self.tokenizer, run_dir)
        as_read = exported.float()  # the hash of the weights as `llm-features` loads them (float32; exact from bf16)
        write_json(Path(run_dir) / LLM_FILE, {"model": "llm", "hash": model_hash(as_read), "origin": self.origin,
                                              "config": self.config.record(), "prompt_version": PROMPT_VERSION,
                                              "shared_prompt": self.units is not None,
                                              "describe": describe(self.model)})


def tokenizer_texts(items: list[QaItem], system: bool) -> list[str]:
    """The BPE's training texts: each distinct prompt once, then every question with its answer (qa_id order)."""
    prompts = list(dict.fromkeys(it.prompt for it in items))
    return ([chat_prefix(p, None, SYSTEM if system else None) for p in prompts]
            + [f"{it.question}\n{chat_completion(it.answer)}" for it in items])
