"""Where a network runs and in what precision: ``--device`` (cpu | cuda | cuda:N) and ``--dtype``.

One :class:`Placement` per command, checked before any data is read, so ``--device cuda`` on a
machine without CUDA is one line and exit 2 (a :class:`~clear_data.errors.ConfigError`). CPU and
float32 are the defaults and take exactly the code path they took before devices existed: nothing
is moved, nothing is autocast, so the bits are unchanged. ``bfloat16`` means autocast (weights and
optimiser state stay float32; matrix products run in bf16), the usual mixed-precision recipe.

Random draws stay on CPU generators everywhere (noise, α) and are moved to the device afterwards:
a GPU run draws the same numbers as a CPU one, so the two differ only by float rounding.
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

import torch

from clear_data.errors import ConfigError

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def check_device(text: str) -> torch.device:
    """``text`` as a torch device that exists here; a one-line ConfigError otherwise."""
    if not _DEVICE.match(str(text)):
        raise ConfigError(f"--device {text}: expected cpu, cuda or cuda:N")
    device = torch.device(text)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            build = f"built with CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
            raise ConfigError(f"--device {text}: CUDA is not available on this machine (torch {torch.__version__}, {build})")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {text}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return device


def check_dtype(text: str) -> torch.dtype:
    if text not in DTYPES:
        raise ConfigError(f"--dtype {text}: expected one of {', '.join(DTYPES)}")
    return DTYPES[text]


@dataclass(frozen=True)
class Placement:
    device: str = "cpu"  # cpu | cuda | cuda:N
    dtype: str = "float32"  # float32 | bfloat16 (autocast)

    def __post_init__(self) -> None:
        check_device(self.device)
        check_dtype(self.dtype)

    @property
    def torch_device(self) -> torch.device:
        return torch.device(self.device)

    @property
    def is_cpu(self) -> bool:
        return self.torch_device.type == "cpu"

    def for_rank(self, local_rank: int) -> "Placement":
        """Under torchrun each process takes its own GPU: ``cuda`` → ``cuda:LOCAL_RANK``."""
        if self.device == "cuda":
            return Placement(f"cuda:{local_rank}", self.dtype)
        return self

    def autocast(self):
        """bf16 autocast when chosen; a no-op context for float32 (the unchanged path)."""
        if self.dtype == "float32":
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.torch_device.type, dtype=DTYPES[self.dtype])

    def record(self) -> dict[str, str]:
        name = torch.cuda.get_device_name(self.torch_device) if self.torch_device.type == "cuda" else "cpu"
        return {"device": self.device, "dtype": self.dtype, "name": name}


def to_device(value: Any, device: torch.device | str) -> Any:
    """Tensors inside ``value`` (dicts, lists, tuples, dataclasses) moved to ``device``; everything else as is.
    On CPU the value itself comes back, untouched."""
    device = torch.device(device)
    if device.type == "cpu":
        return value
    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, dict):
        return {k: to_device(v, device) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(to_device(v, device) for v in value)
    if is_dataclass(value) and not isinstance(value, type):
        return type(value)(**{f.name: to_device(getattr(value, f.name), device) for f in fields(value)})
    return value


def device_of(model: torch.nn.Module) -> torch.device:
    """The device a model's parameters live on (CPU for a model without parameters)."""
    for p in model.parameters():
        return p.device
    return torch.device("cpu")
