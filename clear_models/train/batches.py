"""Sources of training batches with one resume contract, whatever holds the rows.

The loop calls ``set_epoch(e)``, iterates, calls ``record(batch)`` for every batch it consumed and
saves ``state_dict()`` in its checkpoint. After ``load_state_dict`` the same epoch yields exactly
the batches not yet consumed, in the same order and with the same contents as the uninterrupted
run — that is what makes a resumed run equal an uninterrupted one.

* :class:`ArrayBatches`: rows held in memory (trajectories for the VAE), a seeded permutation per
  epoch, dealt to ranks by stride; per-row noise can be drawn per epoch with the rows, so a DDP run
  sees the same noise for a row as a single process does.
* :class:`StreamBatches`: a :class:`~clear_models.data.loader.ParquetStream` (features and what is
  joined to them) through a ``DataLoader``; the stream's own per-consumer offsets resume it.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader

from clear_data.errors import ShapeError
from clear_models.data.loader import ParquetStream, collate


class ArrayBatches:
    """Batches of ``batch_size`` rows of equally long arrays; the last partial batch is dropped."""

    def __init__(self, arrays: dict[str, np.ndarray], batch_size: int, seed: int, rank: int = 0, world_size: int = 1,
                 shuffle: bool = True, to_batch: Callable[[dict[str, np.ndarray]], Any] | None = None,
                 epoch_arrays: Callable[[int], dict[str, np.ndarray]] | None = None):
        lengths = {len(v) for v in arrays.values()}
        if len(lengths) != 1:
            raise ShapeError(f"ArrayBatches: arrays of different lengths {sorted(lengths)}")
        self.arrays, self.batch_size, self.seed = arrays, int(batch_size), int(seed)
        self.rank, self.world_size, self.shuffle = rank, world_size, shuffle
        self.to_batch = to_batch or (lambda rows: {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in rows.items()})
        self.rows = lengths.pop()
        self.epoch_arrays = epoch_arrays  # per-row values drawn per epoch (noise): the same on every rank
        self.epoch, self.consumed = 0, 0

    def __len__(self) -> int:
        return (self.rows // self.world_size) // self.batch_size

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch, self.consumed = int(epoch), 0

    def _order(self) -> np.ndarray:
        order = np.random.default_rng([self.seed, self.epoch]).permutation(self.rows) if self.shuffle else np.arange(self.rows)
        return order[self.rank::self.world_size]

    def __iter__(self) -> Iterator[Any]:
        order = self._order()
        arrays = {**self.arrays, **(self.epoch_arrays(self.epoch) if self.epoch_arrays else {})}
        for b in range(self.consumed, len(self)):
            rows = order[b * self.batch_size:(b + 1) * self.batch_size]
            yield self.to_batch({k: v[rows] for k, v in arrays.items()})

    def record(self, batch: Any) -> None:
        self.consumed += 1

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "consumed": self.consumed, "seed": self.seed, "world_size": self.world_size}

    def load_state_dict(self, state: dict) -> None:
        if state["seed"] != self.seed or state["world_size"] != self.world_size:
            raise ShapeError(f"ArrayBatches: cannot resume a seed {state['seed']} / world {state['world_size']} state "
                             f"with seed {self.seed} / world {self.world_size}")
        self.epoch, self.consumed = int(state["epoch"]), int(state["consumed"])


class StreamBatches:
    """A ParquetStream in batches; ``to_batch`` turns the collated dict into the task's batch record, which
    keeps the rows' ``_position`` as its ``position`` (what :meth:`record` hands back to the stream)."""

    def __init__(self, stream: ParquetStream, batch_size: int, to_batch: Callable[[dict[str, Any]], Any], length: int,
                 num_workers: int = 0):
        self.stream, self.batch_size, self.to_batch, self.num_workers = stream, int(batch_size), to_batch, num_workers
        self.length = int(length)  # full batches per epoch of this process (the rows it will read // batch_size)

    def __len__(self) -> int:
        return self.length

    def set_epoch(self, epoch: int) -> None:
        self.stream.set_epoch(epoch)

    def __iter__(self) -> Iterator[Any]:
        loader = DataLoader(self.stream, batch_size=self.batch_size, collate_fn=collate, num_workers=self.num_workers,
                            drop_last=True)
        for rows in loader:
            yield self.to_batch(rows)

    def record(self, batch: Any) -> None:
        self.stream.record({"_position": batch.position})

    def state_dict(self) -> dict:
        return self.stream.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.stream.load_state_dict(state)
