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
compute on pads, :func:`length_batches` groups examples of similar length (seeded shuffle).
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
                    max_length: int = 1024, system: str | None = SYSTEM) -> list[Example]:
    """:func:`encode_example` of many pairs, tokenised in two batched calls (the same ids, much faster)."""
    prefixes = tokenizer([chat_prefix(p, q, system) for p, q in zip(prompts, questions)], add_special_tokens=False)
    completions = tokenizer([chat_completion(a) for a in answers], add_special_tokens=False)
    return [_example(prefix, completion, max_length)
            for prefix, completion in zip(prefixes["input_ids"], completions["input_ids"])]


def _example(prefix: list[int], completion: list[int], max_length: int) -> Example:
    completion = completion[:max_length]
    keep = max(max_length - len(completion), 0)
    truncated = len(prefix) > keep
    prefix = prefix[len(prefix) - keep:] if keep else []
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


def length_batches(lengths: Sequence[int], batch_size: int, seed: int, shuffle: bool = True) -> list[list[int]]:
    """Indices in batches of similar length: sorted by length (stable), cut into batches, batches shuffled."""
    order = np.argsort(np.asarray(lengths), kind="stable")
    batches = [order[i:i + batch_size].tolist() for i in range(0, len(order), batch_size)]
    if shuffle:
        perm = np.random.default_rng(seed).permutation(len(batches))
        batches = [batches[i] for i in perm]
    return batches


def answer_tokens(batch: dict[str, torch.Tensor]) -> int:
    """Tokens the loss is taken on (labels shifted by one, as transformers does)."""
    return int((batch["labels"][:, 1:] != IGNORE_INDEX).sum())
