"""The optimisation settings every training run shares (a network's own sizes live in its folder)."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 10
    batch_size: int = 64  # per process
    lr: float = 1e-3  # peak, after warmup
    min_lr_ratio: float = 0.1  # cosine decay to lr · this at the last step
    warmup_steps: int = 0
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 1.0  # max global grad norm (0 = off)
    seed: int = 0
    log_every: int = 10  # steps between train_log rows
    checkpoint_every: int = 0  # steps between resume checkpoints (0 = at each epoch end only)
    eval_every_epochs: int = 1  # held-out evaluation every this many epochs (and at the end)
    max_steps: int | None = None  # stop after this many steps in total (resumable; a test's interruption)
    device: str = "cpu"  # cpu | cuda | cuda:N (clear_models.device); where, not what: not part of a run's identity
    dtype: str = "float32"  # float32 | bfloat16 autocast

    @property
    def placement(self):
        from clear_models.device import Placement

        return Placement(self.device, self.dtype)

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.log_every < 1 or self.eval_every_epochs < 1:
            raise ConfigError(f"train: epochs, batch_size, log_every, eval_every_epochs must be >= 1 and lr > 0, got "
                              f"{self.epochs}, {self.batch_size}, {self.log_every}, {self.eval_every_epochs}, {self.lr}")
        from clear_models.device import Placement

        Placement(self.device, self.dtype)  # a one-line error for an unknown name or a missing GPU
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ConfigError(f"train: min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
