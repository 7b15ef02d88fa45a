"""Settings of an LLM fine-tuning run (``clear-data train llm``) and of what its export records.

The job builds one :class:`LlmConfig` from ``[model]``, ``[data]`` and ``[eval]`` of
``pipelines/configs/train_llm.toml``; the export writes it into ``llm.json`` beside the weights,
so ``clear-data llm-features`` reads scenes exactly as the model was trained to (same prompt
view, same system turn).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from clear_data.errors import ConfigError
from clear_data.qa import QA_TYPES
from clear_data.qa.prompt import PromptView
from clear_models.llm.model import PRESETS


@dataclass(frozen=True)
class LlmConfig:
    preset: str = "tiny"  # tiny | tiny-hybrid (clear_models/llm/model.py); ignored with base
    base: str | None = None  # a local Qwen 3.5 checkpoint directory (its tokenizer too)
    vocab_size: int = 2048  # BPE trained on the QA corpus for a preset
    system: bool = False  # a ChatML system turn (tokenizer.SYSTEM) before every prompt
    max_length: int = 768  # tokens per example; longer prompts lose tokens from their front
    view: PromptView = field(default_factory=PromptView)  # what of the stored prompt the model reads
    imported: bool = True  # train on imported ReCogDrive turns too (never evaluated: no grounded value)
    max_train_scenes: int = 0  # > 0: train on the first that many training scenes only (quick runs, tests)
    bucket_tokens: int = 8  # length-bucket width of the training batches (see task.QaBatches)
    share_prompt: bool = False  # a batch unit is a scene: its pairs encoded after one shared prompt (task.QaBatches)
    balance_floor: float = 0.0  # rare answers of a type repeated to about this share (corpus.balance_repeats; 0: off)
    balance_max_repeat: int = 4  # … at most this many times per epoch
    type_repeats: tuple[tuple[str, int], ...] = ()  # (question type, n): its training rows seen n times per epoch
    eval_per_type: int = 64  # held-out questions per type in each evaluation (0: all)
    eval_batch_size: int = 32
    no_think: bool = False  # the assistant turn opens with Qwen 3.5's empty think block (its non-thinking template)
    export_dtype: str = "float32"  # float32 | bfloat16: the exported weights (a --base run: bfloat16, as upstream)
    gradient_checkpointing: bool = False  # recompute activations in backward (a real-size model on a GPU)

    def __post_init__(self) -> None:
        if self.base is None and self.preset not in PRESETS:
            raise ConfigError(f"llm: unknown preset {self.preset!r} (have {', '.join(PRESETS)}), or give --base DIR")
        if self.max_length < 32 or self.vocab_size < 259 or self.bucket_tokens < 1 or self.eval_batch_size < 1:
            raise ConfigError(f"llm: max_length >= 32, vocab_size >= 259, bucket_tokens and eval_batch_size >= 1; got "
                              f"{self.max_length}, {self.vocab_size}, {self.bucket_tokens}, {self.eval_batch_size}")
        if not 0.0 <= self.balance_floor < 1.0 or self.balance_max_repeat < 1:
            raise ConfigError(f"llm: balance_floor in [0, 1) and balance_max_repeat >= 1; got {self.balance_floor}, "
                              f"{self.balance_max_repeat}")
        if any(t not in QA_TYPES or not isinstance(n, int) or n < 1 for t, n in self.type_repeats):
            raise ConfigError(f"llm: type_repeats maps question types ({', '.join(QA_TYPES)}) to integers >= 1, got "
                              f"{dict(self.type_repeats)}")
        if self.export_dtype not in ("float32", "bfloat16"):
            raise ConfigError(f"llm: export_dtype is float32 or bfloat16, got {self.export_dtype!r}")
        if self.eval_per_type < 0 or self.max_train_scenes < 0:
            raise ConfigError(f"llm: eval_per_type and max_train_scenes must be >= 0, got {self.eval_per_type}, "
                              f"{self.max_train_scenes}")

    def record(self) -> dict:
        """JSON of the settings (what llm.json stores)."""
        return asdict(self)


def from_settings(settings: dict) -> LlmConfig:
    """``[model]``, ``[data]``, ``[eval]`` of a train_llm settings dict → :class:`LlmConfig`."""
    model, data, evaluation = (dict(settings.get(k, {})) for k in ("model", "data", "eval"))
    known_model = {"preset", "base", "vocab_size", "system", "max_length", "no_think", "export_dtype",
                   "gradient_checkpointing"}
    known_data = {"imported", "max_train_scenes", "bucket_tokens", "share_prompt", "balance_floor",
                  "balance_max_repeat", "type_repeats", "header", "objects_behind", "max_objects", "templates"}  # templates: read by the job
    known_eval = {"per_type", "batch_size"}
    for name, section, known in (("model", model, known_model), ("data", data, known_data), ("eval", evaluation, known_eval)):
        unknown = set(section) - known
        if unknown:
            raise ConfigError(f"train llm: unknown [{name}] settings {sorted(unknown)} (have {sorted(known)})")
    base = model.get("base") or None
    max_objects = data.get("max_objects", -1)
    view = PromptView(data.get("header", True), data.get("objects_behind", True), None if max_objects < 0 else max_objects)
    return LlmConfig(model.get("preset", "tiny"), str(base) if base else None, model.get("vocab_size", 2048),
                     model.get("system", False), model.get("max_length", 768), view, data.get("imported", True),
                     data.get("max_train_scenes", 0), data.get("bucket_tokens", 8),
                     data.get("share_prompt", False), data.get("balance_floor", 0.0), data.get("balance_max_repeat", 4),
                     tuple(sorted(dict(data.get("type_repeats", {})).items())), evaluation.get("per_type", 64),
                     evaluation.get("batch_size", 32), model.get("no_think", False),
                     model.get("export_dtype", "float32"), model.get("gradient_checkpointing", False))
