"""Held-out QA metrics a reader can check: exact match against the grounded answers, perplexity,
and the majority-answer baseline on the same questions.

* **Questions**: per type at most ``per_type`` held-out rows, a seeded draw (the same every
  evaluation), so each evaluation scores the same questions and the baseline is paired with it.
* **Exact match**: the model answers greedily (no sampling) after ``chat_prefix(prompt,
  question)``; :func:`~clear_data.qa.templates.parse_answer` reads its text back to a value,
  compared with the row's ``answer_value``. A text no template of the type matches is wrong
  (counted apart as *unparsed*). ``plan`` also gets the average displacement (m, x/y over the 8
  waypoints) against the reference of every answer holding at least 8 well-formed ``(x, y,
  heading)`` triples (its first 8, even when the text around them matches no template), the share
  of answers that do, and the majority plan's displacement on all rows; and the *hit rate*, the
  share of plans whose final pose lies within ``HIT_M`` = 2 m of the reference's (one minus the
  miss rate of motion forecasting; an answer without 8 poses misses), the majority plan's too.
  Exact match of 24 rounded numbers is a degenerate measure for a continuous answer: only a plan
  that stays where it is can be matched digit for digit, so no model exceeds the share of
  stationary scenes, which is also the majority plan's score. The hit rate and the displacement
  are the plan's comparison with the baseline.
* **Perplexity**: exp of the mean negative log-likelihood of the reference answer tokens (the
  answer and its closing ``<|im_end|>``, teacher-forced), per type and over all tokens.
* **Majority baseline**: the training split's most frequent ``answer_value`` of the type,
  scored on the same rows.

Batched greedy decoding left-pads the prompts (``generate`` needs the last prompt token at the
end of every row); teacher-forced batches right-pad, like training.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from clear_data.qa import QA_TYPES, Templates, parse_answer
from clear_data.qa.text import NUMBER, numbers_in
from clear_models.device import device_of, to_device
from clear_models.llm.corpus import QaItem
from clear_models.llm.sequences import IGNORE_INDEX, Example, collate
from clear_models.llm.tokenizer import IM_END

PLAN = "plan"
HIT_M = 2.0  # a plan hits when its final pose is this close to the reference's (m)
_TRIPLE = re.compile(rf"\(({NUMBER}), ({NUMBER}), ({NUMBER})\)")


def eval_subset(items: Sequence[QaItem], per_type: int, seed: int) -> list[QaItem]:
    """At most ``per_type`` items of each question type (0: all), a seeded draw, in type then qa_id order."""
    out = []
    for qa_type in QA_TYPES:
        rows = [it for it in items if it.qa_type == qa_type]
        if per_type and len(rows) > per_type:
            rng = np.random.default_rng([seed, QA_TYPES.index(qa_type)])
            rows = [rows[i] for i in sorted(rng.choice(len(rows), per_type, replace=False))]
        out += rows
    return out


def answer_positions(labels: torch.Tensor) -> torch.Tensor:
    """(B, T) labels → (B, T) bool: the positions whose logits predict an answer token (t predicts t + 1)."""
    keep = labels[:, 1:] != IGNORE_INDEX  # (B, T-1)
    return F.pad(keep, (0, 1), value=False)  # (B, T)


def shares_prompts(model) -> bool:
    """Whether batches may share a prompt (:func:`~clear_models.llm.sequences.collate_shared`): every layer
    is full attention. A linear-attention layer's cache holds its recurrent state, which transformers
    updates in place during the suffix pass, so autograd cannot backpropagate through it."""
    layer_types = getattr(model.config, "layer_types", None)  # Qwen 3.5's; another architecture does not share
    return layer_types is not None and all(t == "full_attention" for t in layer_types)


def _prefix_cache(model, batch: dict[str, torch.Tensor]) -> dict:
    """Encode each group's prefix once; the suffix row's inputs: the cache, its positions, and the block
    mask (the prefix, then the earlier tokens of the token's own pair; a pad sees the pads before it).
    (G, 1, S, P + S) additive float mask, which every attention implementation takes as it is."""
    from transformers import DynamicCache

    prefix_mask, pair = batch["prefix_mask"], batch["pair"]
    cache = DynamicCache(config=model.config)
    positions = (prefix_mask.cumsum(-1) - 1).clamp(min=0)  # (G, P) left padding: real tokens from 0
    model.model(input_ids=batch["prefix_ids"], attention_mask=prefix_mask, position_ids=positions,
                cache=cache, use_cache=True)
    span = pair.shape[1]
    own = (pair[:, :, None] == pair[:, None, :]) & torch.ones(span, span, dtype=torch.bool, device=pair.device).tril()  # (G, S, S)
    sees = torch.cat([prefix_mask.bool()[:, None, :].expand(-1, span, -1), own], dim=2)  # (G, S, P + S)
    dtype = model.get_input_embeddings().weight.dtype
    mask = torch.zeros(sees.shape, dtype=dtype, device=sees.device).masked_fill(~sees, torch.finfo(dtype).min)[:, None]
    return {"cache": cache, "use_cache": True, "attention_mask": mask, "position_ids": batch["position_ids"]}


def answer_logits(model, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Logits at the answer positions only (the LM head skips the prompt): (N, V), targets (N,), row (N,).
    A shared-prompt batch (``prefix_ids``, rows are groups) gives the same numbers as its full examples."""
    keep = answer_positions(batch["labels"])  # (B, T)
    if "prefix_ids" in batch:
        inputs = _prefix_cache(model, batch)
    else:
        inputs = {"attention_mask": batch["attention_mask"], "use_cache": False}
    out = model(input_ids=batch["input_ids"], logits_to_keep=keep, **inputs)
    targets = batch["labels"][:, 1:][keep[:, :-1]]  # (N,)
    rows = keep.nonzero()[:, 0]  # (N,)
    return out.logits.float(), targets, rows


def answer_nll(model, examples: Sequence[Example], pad_id: int, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Summed NLL (nats) and token count of each example's answer, teacher-forced: (N,), (N,)."""
    nll, count = np.zeros(len(examples)), np.zeros(len(examples), dtype=np.int64)
    order = np.argsort([len(e) for e in examples], kind="stable")
    device = device_of(model)
    with torch.no_grad():
        for start in range(0, len(order), batch_size):
            index = order[start:start + batch_size]
            logits, targets, rows = answer_logits(model, to_device(collate([examples[i] for i in index], pad_id), device))
            losses = F.cross_entropy(logits, targets, reduction="none").double().cpu()  # (N,)
            rows = rows.cpu()
            nll[index] += torch.zeros(len(index), dtype=torch.float64).index_add_(0, rows, losses).numpy()
            count[index] += np.bincount(rows.numpy(), minlength=len(index))
    return nll, count


def greedy_answers(model, tokenizer, prompts: Sequence[Sequence[int]], max_new_tokens: int, batch_size: int,
                   pad_id: int, eos_id: int) -> list[str]:
    """Greedy completions of token-id prompts, cut at the first ``<|im_end|>``, as text."""
    texts: list[str] = [""] * len(prompts)
    order = np.argsort([len(p) for p in prompts], kind="stable")
    with torch.no_grad():
        for start in range(0, len(order), batch_size):
            index = order[start:start + batch_size]
            width = max(len(prompts[i]) for i in index)
            ids = torch.full((len(index), width), pad_id, dtype=torch.long)  # (B, T) left-padded
            mask = torch.zeros((len(index), width), dtype=torch.long)  # (B, T)
            for row, i in enumerate(index):
                ids[row, width - len(prompts[i]):] = torch.tensor(prompts[i], dtype=torch.long)
                mask[row, width - len(prompts[i]):] = 1
            ids, mask = ids.to(device_of(model)), mask.to(device_of(model))
            out = model.generate(input_ids=ids, attention_mask=mask, max_new_tokens=max_new_tokens, do_sample=False,
                                 num_beams=1, eos_token_id=eos_id, pad_token_id=pad_id)
            for row, i in enumerate(index):
                new = out[row, width:].tolist()
                new = new[:new.index(eos_id)] if eos_id in new else new
                texts[i] = tokenizer.decode(new, skip_special_tokens=False).split(IM_END)[0]
    return texts


def plan_numbers(text: str, poses: int = 8) -> list[float] | None:
    """The first ``poses`` ``(x, y, heading)`` triples of a text, flat, or None when it holds fewer."""
    found = _TRIPLE.findall(text)
    return [float(v) for triple in found[:poses] for v in triple] if len(found) >= poses else None


def plan_displacement(text_numbers: Sequence[float], truth: Sequence[float]) -> np.ndarray | None:
    """x/y displacement (m) of each pose of two plans given as flat numbers; None unless their sizes agree.  (P,)"""
    a, b = np.asarray(text_numbers, dtype=float), np.asarray(truth, dtype=float)
    if a.size != b.size or a.size % 3 or not a.size:
        return None
    return np.linalg.norm(a.reshape(-1, 3)[:, :2] - b.reshape(-1, 3)[:, :2], axis=1)


def plan_ade(text_numbers: Sequence[float], truth: Sequence[float]) -> float | None:
    """Mean x/y displacement (m) of two 8-pose plans given as flat numbers; None unless both have 8 poses."""
    d = plan_displacement(text_numbers, truth)
    return None if d is None else float(d.mean())


def plan_hit(text_numbers: Sequence[float] | None, truth: Sequence[float]) -> bool:
    """The plan's final pose lies within ``HIT_M`` of the reference's (False without a comparable plan)."""
    d = None if text_numbers is None else plan_displacement(text_numbers, truth)
    return d is not None and bool(d[-1] <= HIT_M)


@dataclass(frozen=True)
class TypeReport:
    qa_type: str
    questions: int
    exact: float  # share of exact matches
    majority: float  # the majority answer's share on the same questions
    majority_value: str
    unparsed: float  # share of answers no template of the type reads
    perplexity: float
    answer_tokens: int
    plan_ade_m: float | None = None  # plan: average displacement of the answers holding 8 poses
    plan_ade_share: float | None = None  # … the share of answers that do
    majority_plan_ade_m: float | None = None
    plan_hit: float | None = None  # plan: share of final poses within HIT_M of the reference's
    majority_plan_hit: float | None = None


def score(items: Sequence[QaItem], answers: Sequence[str], nll: np.ndarray, count: np.ndarray, majority: dict[str, str],
          templates: Templates) -> dict[str, TypeReport]:
    """Per question type: exact match, baseline, unparsed share, perplexity (see the module docstring)."""
    reports = {}
    for qa_type in QA_TYPES:
        rows = [i for i, it in enumerate(items) if it.qa_type == qa_type]
        if not rows:
            continue
        parsed = [parse_answer(templates, qa_type, answers[i]) for i in rows]
        exact = [p is not None and p.value == items[i].answer_value for p, i in zip(parsed, rows)]
        base = majority.get(qa_type, "")
        tokens = int(count[rows].sum())
        ade = share = majority_ade = hit = majority_hit = None
        if qa_type == PLAN:
            poses = [plan_numbers(answers[i]) for i in rows]
            truth = [numbers_in(items[i].answer_value) for i in rows]
            own = [plan_ade(p, t) for p, t in zip(poses, truth) if p is not None]
            ade, share = (float(np.mean(own)) if own else None), len(own) / len(rows)
            majority_ade = float(np.mean([plan_ade(numbers_in(base), t) for t in truth]))
            hit = float(np.mean([plan_hit(p, t) for p, t in zip(poses, truth)]))
            majority_hit = float(np.mean([plan_hit(numbers_in(base), t) for t in truth]))
        reports[qa_type] = TypeReport(
            qa_type, len(rows), float(np.mean(exact)), float(np.mean([items[i].answer_value == base for i in rows])), base,
            float(np.mean([p is None for p in parsed])), math.exp(nll[rows].sum() / max(tokens, 1)), tokens, ade, share,
            majority_ade, hit, majority_hit)
    return reports


def flat_metrics(reports: dict[str, TypeReport], nll: np.ndarray, count: np.ndarray) -> dict[str, float]:
    """What the training log records per evaluation (the curves): exact match per type and their mean,
    the overall answer perplexity, the unparsed share, the plan displacement."""
    out = {f"heldout_exact_{t}": r.exact for t, r in reports.items()}
    out["heldout_exact_mean"] = float(np.mean([r.exact for r in reports.values()]))
    out["heldout_ppl"] = math.exp(nll.sum() / max(int(count.sum()), 1))
    out["heldout_unparsed"] = float(sum(r.unparsed * r.questions for r in reports.values())
                                    / max(sum(r.questions for r in reports.values()), 1))
    plan = reports.get(PLAN)
    if plan is not None and plan.plan_ade_m is not None:
        out["heldout_plan_ade_m"] = plan.plan_ade_m
    if plan is not None:
        out["heldout_plan_hit"] = plan.plan_hit
    return out
