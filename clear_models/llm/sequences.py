"""QA pairs → token ids with answer-only labels, and padded batches.

An example is ``chat_prefix(prompt, question)`` + ``chat_completion(answer)``, the two tokenised
separately and concatenated, so the prompt/answer boundary is exact: labels are -100 on every
prompt token and equal the ids on the answer and its closing ``<|im_end|>`` — the causal-LM loss
(transformers shifts the labels itself) is on the answer only.

Padding, not packing: a batch is right-padded to its longest example (``attention_mask`` 0 and
labels -100 on pads). Packing several QA pairs into one row would need a block-diagonal mask for
full attention and a state reset for Qwen 3.5's linear-attention layers, whose recurrence runs
through the whole row; without them packed pairs would see each other. Right padding is exact for
both layer kinds, because pads come after every real token of a causal model. To waste little
compute on pads, the training batches group examples of similar length (``task.QaBatches``).

**A shared prompt** (:func:`collate_shared`): the QA pairs of one scene all start with the same
scene prompt, the bulk of every example (~300 of ~345 tokens). A group of them becomes one
left-padded *prefix* row (the tokens they all start with, :func:`shared_prefix`) and one
*suffix* row holding the rest of every pair (question, answer) one after the other. The model
encodes the prefix once and the suffix row attends to it through the key/value cache, under a
block mask: a token sees the prefix and the earlier tokens of its own pair, never another pair;
each pair's positions continue from the prefix's length
(:func:`~clear_models.llm.evaluate.answer_logits`). Every answer token's logits are those of its
full example — the same loss, about 4× fewer tokens.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from clear_models.llm.tokenizer import SYSTEM, chat_completion, chat_prefix

IGNORE_INDEX = -100


@dataclass(frozen=True)
class Example:
    input_ids: tuple[int, ...]
    labels: tuple[int, ...]  # IGNORE_INDEX on prompt tokens
    truncated: bool  # prompt tokens were dropped from the front to fit max_length

    def __len__(self) -> int:
        return len(self.input_ids)


def encode_example(tokenizer, prompt: str, question: str, answer: str, max_length: int = 1024,
                   system: str | None = SYSTEM) -> Example:
    """One QA pair; past ``max_length`` the prompt loses tokens from its front (the answer is kept whole
    unless it alone is longer, then its end is cut)."""
    prefix = tokenizer(chat_prefix(prompt, question, system), add_special_tokens=False)["input_ids"]
    completion = tokenizer(chat_completion(answer), add_special_tokens=False)["input_ids"]
    return _example(prefix, completion, max_length)


def encode_examples(tokenizer, prompts: Sequence[str], questions: Sequence[str], answers: Sequence[str],
                    max_length: int = 1024, system: str | None = SYSTEM, no_think: bool = False) -> list[Example]:
    """:func:`encode_example` of many pairs, tokenised in two batched calls (the same ids, much faster)."""
    prefixes = tokenizer([chat_prefix(p, q, system, no_think) for p, q in zip(prompts, questions)],
                         add_special_tokens=False)
    completions = tokenizer([chat_completion(a) for a in answers], add_special_tokens=False)
    return [_example(prefix, completion, max_length)
            for prefix, completion in zip(prefixes["input_ids"], completions["input_ids"])]


def _example(prefix: list[int], completion: list[int], max_length: int) -> Example:
    completion = completion[:max_length]
    keep = max(max_length - len(completion), 0)
    truncated = len(prefix) > keep
    prefix = prefix[len(prefix) - keep:] if truncated else prefix  # keep = 0 drops all of it
    return Example(tuple(prefix + completion), tuple([IGNORE_INDEX] * len(prefix) + completion), truncated)


def collate(examples: Sequence[Example], pad_id: int) -> dict[str, torch.Tensor]:
    """Right-padded batch: input_ids (B, T), attention_mask (B, T), labels (B, T)."""
    width = max(len(e) for e in examples)
    ids = torch.full((len(examples), width), pad_id, dtype=torch.long)  # (B, T)
    labels = torch.full((len(examples), width), IGNORE_INDEX, dtype=torch.long)  # (B, T)
    mask = torch.zeros((len(examples), width), dtype=torch.long)  # (B, T)
    for row, e in enumerate(examples):
        n = len(e)
        ids[row, :n] = torch.tensor(e.input_ids, dtype=torch.long)
        labels[row, :n] = torch.tensor(e.labels, dtype=torch.long)
        mask[row, :n] = 1
    return {"input_ids": ids, "attention_mask": mask, "labels": labels}


def first_answer(example: Example) -> int:
    """Index of the first answer token (labels are IGNORE_INDEX before it)."""
    return next((t for t, v in enumerate(example.labels) if v != IGNORE_INDEX), len(example))


def shared_prefix(examples: Sequence[Example]) -> int:
    """Tokens every example of a group starts with that no loss position needs: their longest common
    prefix, cut before the position that predicts the first answer token (position t predicts t + 1)."""
    ids = [np.asarray(e.input_ids) for e in examples]
    n = min(len(i) for i in ids)
    same = np.ones(n, dtype=bool)  # (n,) token t agrees in every example
    for other in ids[1:]:
        same &= other[:n] == ids[0][:n]
    common = n if same.all() else int(np.argmin(same))
    return min(common, min(first_answer(e) for e in examples) - 1)


def collate_shared(groups: Sequence[Sequence[Example]], pad_id: int) -> dict[str, torch.Tensor]:
    """Groups of examples with a common prompt → one prefix row and one suffix row per group (see the module
    docstring). prefix_ids / prefix_mask (G, P) left-padded; input_ids, labels, pair (G, S) the pairs'
    suffixes one after the other, right-padded (pair -1 on pads); position_ids (G, S)."""
    cut = [shared_prefix(g) for g in groups]
    if min(cut) < 1:
        raise ValueError("collate_shared: a group shares no prompt token (form it of untruncated examples)")
    width = max(cut)
    rows = [[(e.input_ids[p:], e.labels[p:]) for e in g] for g, p in zip(groups, cut)]
    span = max(sum(len(ids) for ids, _ in row) for row in rows)
    prefix_ids = torch.full((len(groups), width), pad_id, dtype=torch.long)  # (G, P)
    prefix_mask = torch.zeros((len(groups), width), dtype=torch.long)  # (G, P)
    ids = torch.full((len(groups), span), pad_id, dtype=torch.long)  # (G, S)
    labels = torch.full((len(groups), span), IGNORE_INDEX, dtype=torch.long)  # (G, S)
    pair = torch.full((len(groups), span), -1, dtype=torch.long)  # (G, S)
    positions = torch.zeros((len(groups), span), dtype=torch.long)  # (G, S)
    for r, (g, p, row) in enumerate(zip(groups, cut, rows)):
        prefix_ids[r, width - p:] = torch.tensor(g[0].input_ids[:p], dtype=torch.long)
        prefix_mask[r, width - p:] = 1
        at = 0
        for k, (suffix_ids, suffix_labels) in enumerate(row):
            n = len(suffix_ids)
            ids[r, at:at + n] = torch.tensor(suffix_ids, dtype=torch.long)
            labels[r, at:at + n] = torch.tensor(suffix_labels, dtype=torch.long)
            pair[r, at:at + n] = k
            positions[r, at:at + n] = torch.arange(p, p + n)
            at += n
    return {"input_ids": ids, "labels": labels, "pair": pair, "position_ids": positions, "prefix_ids": prefix_ids,
            "prefix_mask": prefix_mask}


def answer_tokens(batch: dict[str, torch.Tensor]) -> int:
    """Tokens the loss is taken on (labels shifted by one, as transformers does)."""
    return int((batch["labels"][:, 1:] != IGNORE_INDEX).sum())
