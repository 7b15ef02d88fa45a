"""Qwen 3.5 text models: tiny presets built in code, or a real checkpoint from a local directory.

``Qwen3_5ForCausalLM`` with a ``Qwen3_5TextConfig``. Tiny presets set ``head_dim`` and every
``linear_*`` size (the defaults are the 9B model's); ``tiny`` is all full attention (fast on a
CPU), ``tiny-hybrid`` keeps Qwen 3.5's layout (three Gated-DeltaNet linear-attention layers per
full-attention one), which on a CPU runs the reference PyTorch kernels. A real checkpoint
(``--base DIR``) may be the text model or the vision-language ``Qwen3_5ForConditionalGeneration``
one (``Qwen/Qwen3.5-0.8B`` is): ``from_pretrained`` takes its ``text_config`` and text-tower weights
and drops the vision tower and the MTP head. Only text is fed; camera images are not.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from clear_data.errors import ConfigError
from clear_data.tables.files import follow_umask
from clear_models.llm.tokenizer import load_tokenizer, special_ids
from clear_models.train.checkpoint import model_hash

FULL, LINEAR = "full_attention", "linear_attention"


@dataclass(frozen=True)
class QwenPreset:
    hidden_size: int = 128
    intermediate_size: int = 512
    num_layers: int = 4
    num_heads: int = 4
    num_kv_heads: int = 2
    head_dim: int = 32
    linear_key_heads: int = 4
    linear_value_heads: int = 4  # a multiple of linear_key_heads
    linear_key_dim: int = 32
    linear_value_dim: int = 32
    conv_kernel: int = 4
    hybrid: bool = False  # False: every layer full attention; True: [linear × 3, full] repeated
    max_positions: int = 2048
    rope_theta: float = 10000.0

    def __post_init__(self) -> None:
        if self.num_heads % self.num_kv_heads or self.linear_value_heads % self.linear_key_heads:
            raise ConfigError(f"llm preset: heads must be multiples of kv heads (and linear value of key heads): {self}")
        if self.hybrid and self.num_layers % 4:
            raise ConfigError(f"llm preset: a hybrid layout needs a multiple of 4 layers, got {self.num_layers}")

    @property
    def layer_types(self) -> list[str]:
        return [FULL if not self.hybrid or i % 4 == 3 else LINEAR for i in range(self.num_layers)]


PRESETS = {"tiny": QwenPreset(), "tiny-hybrid": QwenPreset(hybrid=True)}


def preset(name: str) -> QwenPreset:
    if name not in PRESETS:
        raise ConfigError(f"llm: unknown preset {name!r} (have {', '.join(PRESETS)})")
    return PRESETS[name]


def text_config(spec: QwenPreset, vocab_size: int, pad_id: int, eos_id: int):
    from transformers import Qwen3_5TextConfig

    return Qwen3_5TextConfig(
        vocab_size=vocab_size, hidden_size=spec.hidden_size, intermediate_size=spec.intermediate_size,
        num_hidden_layers=spec.num_layers, num_attention_heads=spec.num_heads, num_key_value_heads=spec.num_kv_heads,
        head_dim=spec.head_dim, linear_num_key_heads=spec.linear_key_heads, linear_num_value_heads=spec.linear_value_heads,
        linear_key_head_dim=spec.linear_key_dim, linear_value_head_dim=spec.linear_value_dim,
        linear_conv_kernel_dim=spec.conv_kernel, layer_types=spec.layer_types, max_position_embeddings=spec.max_positions,
        rope_parameters={"rope_type": "default", "rope_theta": spec.rope_theta, "partial_rotary_factor": 0.25},
        tie_word_embeddings=True, pad_token_id=pad_id, bos_token_id=None, eos_token_id=eos_id)


def build_model(spec: QwenPreset | str, tokenizer, seed: int = 0):
    """A freshly initialised model sized for ``tokenizer``; the global torch RNG is left untouched."""
    from transformers import Qwen3_5ForCausalLM

    spec = preset(spec) if isinstance(spec, str) else spec
    ids = special_ids(tokenizer)
    config = text_config(spec, len(tokenizer), ids["pad"], ids["eos"])
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Qwen3_5ForCausalLM(config)


def _model_type(directory: Path, flag: str = "--base") -> str:
    """The checkpoint's ``model_type``; a `train llm` run that has not exported yet is named as such (its
    directory holds run.json and checkpoint/, not config.json), whichever option pointed at it."""
    path = directory / "config.json"
    if not path.is_file():
        if (directory / "run.json").is_file() or (directory / "checkpoint").is_dir():
            raise ConfigError(f"{flag} {directory}: run not finished (no exported model yet); rerun "
                              "`clear-data train llm` with the same --name to complete it")
        raise ConfigError(f"{flag} {directory}: no config.json (expected a transformers checkpoint directory)")
    try:
        return json.loads(path.read_text()).get("model_type", "")
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{flag} {directory}/config.json: not valid JSON ({exc.msg})") from None


def load_model(directory: Path, dtype: torch.dtype = torch.float32, flag: str = "--base"):
    """A checkpoint's causal LM: Qwen 3.5 text or VL (its text tower), else any ``AutoModelForCausalLM``."""
    from transformers import AutoModelForCausalLM, Qwen3_5ForCausalLM

    directory = Path(directory)
    kind = _model_type(directory, flag)
    cls = Qwen3_5ForCausalLM if kind in ("qwen3_5", "qwen3_5_text") else AutoModelForCausalLM
    return cls.from_pretrained(str(directory), dtype=dtype, local_files_only=True)


def load_base(directory: Path, dtype: torch.dtype = torch.float32, flag: str = "--base"):
    """(model, tokenizer) of a local checkpoint directory (``--base DIR``; ``flag`` names the option in errors)."""
    model = load_model(directory, dtype, flag)
    return model, load_tokenizer(directory)


def save_model(model, tokenizer, directory: Path) -> Path:
    """``save_pretrained`` of both into one directory, which :func:`load_base` reads back."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(str(directory))
    tokenizer.save_pretrained(str(directory))
    follow_umask(directory)  # safetensors writes the weight files 0600
    return directory


def describe(model) -> dict:
    """Sizes worth logging: parameters, layers and their types, hidden size, vocabulary."""
    cfg = model.config
    return {"parameters": sum(p.numel() for p in model.parameters()), "layers": cfg.num_hidden_layers,
            "layer_types": list(cfg.layer_types), "hidden_size": cfg.hidden_size, "vocab_size": cfg.vocab_size}


__all__ = ["PRESETS", "QwenPreset", "build_model", "describe", "load_base", "load_model", "model_hash",
           "preset", "save_model", "text_config"]
