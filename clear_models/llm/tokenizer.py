"""Tokenizer of the tiny LLM and the chat layout every sequence uses.

Tests and the demo train a byte-level BPE on the QA corpus with ``tokenizers``: Qwen's own
pre-tokenizer (its split regex — one digit per token, which keeps numbers learnable — then
byte-level), so any string encodes and decodes back exactly; three specials with Qwen's names
(``<|endoftext|>`` = pad, ``<|im_start|>``, ``<|im_end|>`` = eos). Training is deterministic:
the same texts in the same order give the same ``tokenizer.json``. A real checkpoint brings its
own tokenizer (:func:`load_tokenizer` on its directory); the chat layout below is ChatML, which
Qwen's tokenizer knows, so the same formatting serves both.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from clear_data.errors import ConfigError

PAD, IM_START, IM_END = "<|endoftext|>", "<|im_start|>", "<|im_end|>"
SPECIALS = (PAD, IM_START, IM_END)  # ids 0, 1, 2 in a trained tokenizer
SYSTEM = "You are the cognition module of an autonomous car. Answer questions about the driving scene."
QWEN_SPLIT = (r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+"
              r"|\s+(?!\S)|\s+")


# Qwen 3.5's own chat template, non-thinking mode (its default for a served chat): the assistant's turn opens
# with an empty reasoning block. A pretrained model reads and answers after it; the tiny presets never saw it.
NO_THINK = "<think>\n\n</think>\n\n"


def chat_prefix(prompt: str, question: str | None = None, system: str | None = SYSTEM, no_think: bool = False) -> str:
    """ChatML up to the assistant's turn: the scene prompt, then the question (if any).

    With ``question=None`` this is the hidden-state text of a scene: its last tokens
    (``<|im_end|>``, ``<|im_start|>assistant``, newline) are the same in every scene and attend to
    all of the prompt, which is why the last-K selection reads them.
    """
    user = prompt if question is None else f"{prompt}\n\n{question}"
    head = f"{IM_START}system\n{system}{IM_END}\n" if system else ""
    return f"{head}{IM_START}user\n{user}{IM_END}\n{IM_START}assistant\n" + (NO_THINK if no_think else "")


def chat_completion(answer: str) -> str:
    """The assistant's text, closed by ``<|im_end|>`` (the eos the model learns to emit)."""
    return f"{answer}{IM_END}"


def train_tokenizer(texts: Iterable[str], vocab_size: int = 2048, min_frequency: int = 2):
    """A byte-level BPE over ``texts`` wrapped as a transformers tokenizer (see the module docstring)."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    texts = list(texts)
    if not texts:
        raise ConfigError("tokenizer: no texts to train on")
    if vocab_size < 256 + len(SPECIALS):
        raise ConfigError(f"tokenizer: vocab_size must be >= {256 + len(SPECIALS)} (bytes + specials), got {vocab_size}")
    tok = Tokenizer(models.BPE(unk_token=None, byte_fallback=False))
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(QWEN_SPLIT), behavior="isolated"),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)])
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=min_frequency, special_tokens=list(SPECIALS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(texts, trainer=trainer, length=len(texts))
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=PAD, eos_token=IM_END,
                                   additional_special_tokens=[IM_START], padding_side="right", model_max_length=4096)


def save_tokenizer(tokenizer, directory: Path) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer.save_pretrained(str(directory))
    return directory


def load_tokenizer(directory: Path):
    """A tokenizer directory (ours, or a checkpoint's); pad falls back to eos when it has none."""
    from transformers import AutoTokenizer

    directory = Path(directory)
    if not (directory / "tokenizer.json").is_file() and not (directory / "tokenizer_config.json").is_file():
        raise ConfigError(f"{directory}: no tokenizer (tokenizer.json / tokenizer_config.json)")
    tokenizer = AutoTokenizer.from_pretrained(str(directory), local_files_only=True)
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    tokenizer.padding_side = "right"
    return tokenizer


def special_ids(tokenizer) -> dict[str, int]:
    """pad / eos / im_start ids the model config and the sequences need."""
    ids = {name: tokenizer.convert_tokens_to_ids(tok) for name, tok in (("pad", tokenizer.pad_token), ("eos", IM_END),
                                                                         ("im_start", IM_START))}
    unknown = getattr(tokenizer, "unk_token_id", None)
    missing = [n for n, i in ids.items() if i is None or (unknown is not None and i == unknown and n != "pad")]
    if missing:
        raise ConfigError(f"tokenizer has no {missing} token (ChatML {IM_START} / {IM_END} needed)")
    return ids
