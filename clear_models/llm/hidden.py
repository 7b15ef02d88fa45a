"""Hidden states H_LLM of scene prompts: chosen layers, the last K tokens (or every token), float16.

Texts are tokenised without special tokens (the ChatML markers are in the text: pass
``chat_prefix(scene_prompt)``), cut from the front to ``max_length``, right-padded per batch.
Right padding leaves every real token's states as without padding: pads come after it and a
causal model — full attention and Qwen 3.5's linear-attention recurrence alike — never looks
ahead. Layer indices address ``output_hidden_states``: 0 is the embedding output, ``-1`` (=
``num_hidden_layers``) the last layer after the final norm, what the LM head reads.

Token selection: ``last_k=K`` gives (N, L, K, D) right-aligned — slot K-1 is always the final
token — with ``mask`` (N, K) False on the slots before a prompt shorter than K; ``last_k=None``
gives every token, (N, L, T_max, D) left-aligned, ``mask`` (N, T_max) False on padding. The same
model, texts, batch size and thread settings give the same bytes; a different batch composition
may move values by float rounding (matrix shapes change), so extract with a fixed batch size.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from clear_data.errors import ConfigError
from clear_models.device import device_of


@dataclass(frozen=True)
class HiddenStates:
    states: np.ndarray  # (N, L, K, D) float16 (K = T_max when every token is kept)
    mask: np.ndarray  # (N, K) bool: a real token in that slot
    lengths: np.ndarray  # (N,) int64 tokens of each (cut) text
    layers: tuple[int, ...]  # hidden_states indices, as given
    last_k: int | None


def _layer_indices(layers: Sequence[int], num_layers: int) -> list[int]:
    out = []
    for layer in layers:
        index = layer + num_layers + 1 if layer < 0 else layer
        if not 0 <= index <= num_layers:
            raise ConfigError(f"hidden states: layer {layer} out of range for {num_layers} layers (0 … {num_layers}, or < 0)")
        out.append(index)
    return out


def extract_hidden(model, tokenizer, texts: Sequence[str], layers: Sequence[int] = (-1,), last_k: int | None = 8,
                   batch_size: int = 8, max_length: int = 1024) -> HiddenStates:
    """Hidden states of ``texts`` (see the module docstring)."""
    if last_k is not None and last_k < 1:
        raise ConfigError(f"hidden states: last_k must be >= 1 or None, got {last_k}")
    if not texts:
        raise ConfigError("hidden states: no texts")
    index = _layer_indices(layers, model.config.num_hidden_layers)
    ids = [tokenizer(t, add_special_tokens=False)["input_ids"][-max_length:] for t in texts]
    if any(not i for i in ids):
        raise ConfigError("hidden states: a text encodes to no tokens")
    lengths = np.array([len(i) for i in ids], dtype=np.int64)
    width = last_k if last_k is not None else int(lengths.max())
    dim = model.config.hidden_size
    states = np.zeros((len(ids), len(index), width, dim), dtype=np.float16)  # (N, L, K, D)
    mask = np.zeros((len(ids), width), dtype=bool)  # (N, K)
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
    was_training = model.training
    model.eval()
    device = device_of(model)
    try:
        with torch.inference_mode():
            for start in range(0, len(ids), batch_size):
                chunk = ids[start:start + batch_size]
                t = max(len(c) for c in chunk)
                batch = torch.full((len(chunk), t), pad, dtype=torch.long)  # (B, T)
                attention = torch.zeros((len(chunk), t), dtype=torch.long)  # (B, T)
                for row, c in enumerate(chunk):
                    batch[row, :len(c)] = torch.tensor(c, dtype=torch.long)
                    attention[row, :len(c)] = 1
                batch, attention = batch.to(device), attention.to(device)
                out = model(input_ids=batch, attention_mask=attention, output_hidden_states=True, use_cache=False,
                            logits_to_keep=1)  # the LM head on one position: the states are all we read
                stacked = torch.stack([out.hidden_states[i] for i in index], dim=1).float().cpu()  # (B, L, T, D)
                for row, c in enumerate(chunk):
                    n, r = len(c), start + row
                    if last_k is None:
                        states[r, :, :n] = stacked[row, :, :n].numpy().astype(np.float16)
                        mask[r, :n] = True
                    else:
                        k = min(n, last_k)
                        states[r, :, width - k:] = stacked[row, :, n - k:n].numpy().astype(np.float16)
                        mask[r, width - k:] = True
    finally:
        model.train(was_training)
    return HiddenStates(states, mask, lengths, tuple(layers), last_k)
