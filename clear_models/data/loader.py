"""Streaming parquet reader for training: a torch ``IterableDataset`` that never loads a table whole.

Units of work are parquet **row groups** (after partition and statistics pruning by ``filter``).
Each epoch the units are permuted with ``(seed, epoch)`` and dealt to the ``world_size ×
num_workers`` consumers (distributed rank × DataLoader worker) greedily by row count, so the
consumers read disjoint row groups and every row is yielded exactly once per epoch across all of
them. Each consumer streams its row groups in record batches (only the projected ``columns``)
through a shuffle buffer seeded with ``(seed, epoch, consumer)``: the same seed, epoch and layout
give the same order, whatever the timing of workers.

Every table comes through whole: a null value is filled (NaN for floats and float lists of a
declared shape, 0 for integers, "" for strings, False for booleans) and the row gains
``"<column>__valid"`` (bool) for each nullable column, so a batch never holds ``None``. Rows keep
ragged lists (``roadblock_ids``, metric-cache arrays) as lists; :func:`collate` stacks what stacks
and keeps the rest as lists (``DataLoader(stream, collate_fn=collate)``).

Resuming mid-epoch: every row carries ``row[POSITION_KEY] = [consumer, offset, num_workers]``
(``offset`` = rows that consumer yielded before it). The training loop calls
``stream.record(batch)`` on each batch it *consumed*; ``state_dict()`` then holds the consumed
prefix length of every consumer, and after ``load_state_dict`` each consumer replays its stream
and skips that prefix — no repeats, no gaps, prefetched-but-unused rows come again. Resume needs
the same seed, world size and number of workers (checked). Call ``set_epoch(e)`` before each
epoch (a new epoch clears the resume offsets; the resumed epoch keeps them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import torch
from torch.utils.data import IterableDataset, get_worker_info

from clear_data.errors import NoDataError, SchemaError, ShapeError

POSITION_KEY = "_position"
_RANDOM_BLOCK = 4096  # shuffle-buffer random indices are drawn in blocks of this many


@dataclass(frozen=True)
class Unit:
    """One parquet row group: the smallest piece a consumer reads."""

    fragment: ds.ParquetFileFragment  # restricted to this row group
    path: str
    row_group: int
    num_rows: int  # from the footer, before row-level filtering


VALID_SUFFIX = "__valid"


def _fill_value(kind: pa.DataType):
    if pa.types.is_floating(kind):
        return float("nan")
    if pa.types.is_integer(kind):
        return 0
    if pa.types.is_boolean(kind):
        return False
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return ""
    return None


def _filled(array: pa.Array, shape: tuple | None) -> pa.Array:
    """Nulls replaced by the column's fill value (list rows: a NaN list of the declared ``shape``)."""
    kind = array.type
    if pa.types.is_list(kind) or pa.types.is_large_list(kind):
        leaf = kind
        while pa.types.is_list(leaf) or pa.types.is_large_list(leaf):
            leaf = leaf.value_type
        if shape and all(d is not None for d in shape) and pa.types.is_floating(leaf):
            return pc.fill_null(array, pa.scalar(np.full(shape, np.nan).tolist(), kind))
        return pc.fill_null(array, pa.scalar([], kind))
    fill = _fill_value(kind)
    return pc.fill_null(array, pa.scalar(fill, kind)) if fill is not None else array


def column_to_numpy(array: pa.Array, shape: tuple | None = None) -> np.ndarray | list:
    """Arrow column → (N, *shape) numpy when list lengths are uniform, else a list of per-row arrays.

    Nulls are filled first (see the module docstring); ``shape``: the declared shape of a list column.
    """
    if isinstance(array, pa.ChunkedArray):
        array = array.combine_chunks()
    if array.null_count:
        array = _filled(array, shape)
    kind = array.type
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        return np.asarray(array.to_pylist(), dtype=object)
    if not (pa.types.is_list(kind) or pa.types.is_large_list(kind)):
        return np.array(array.to_numpy(zero_copy_only=False))  # a writable copy: torch refuses read-only views
    shape: list[int] = []
    level = array
    while pa.types.is_list(level.type) or pa.types.is_large_list(level.type):
        if level.null_count:
            break
        lengths = np.diff(level.offsets.to_numpy())
        if len(lengths) and (lengths != lengths[0]).any():
            break
        shape.append(int(lengths[0]) if len(lengths) else 0)
        level = level.flatten()
    else:
        return np.array(level.to_numpy(zero_copy_only=False)).reshape((len(array), *shape))
    return [_row_value(row) for row in array.to_pylist()]


def _row_value(row):
    """A ragged list row: a numpy array when it is rectangular, else the Python value."""
    try:
        return np.asarray(row)
    except ValueError:  # ragged nested lists
        return row


def collate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A batch of stream rows: numbers and equal-shape arrays stacked into tensors, the rest kept as lists.

    ``default_collate`` stacks too, but fails on strings of a batch and on ragged lists (a scene's
    route, a metric cache's per-object arrays).
    """
    out: dict[str, Any] = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        first = values[0]
        if isinstance(first, np.ndarray) and first.dtype.kind in "biuf" and all(
                isinstance(v, np.ndarray) and v.dtype.kind in "biuf" and v.shape == first.shape for v in values):
            out[key] = torch.from_numpy(np.stack(values))
        elif isinstance(first, (bool, int, float, np.bool_, np.integer, np.floating)):
            out[key] = torch.as_tensor(np.asarray(values))
        else:
            out[key] = values
    return out


def _declared_shape(field: pa.Field) -> tuple | None:
    """The ``shape`` a declared schema puts in a field's metadata ("8,3"; "*" = any), if any."""
    text = (field.metadata or {}).get(b"shape")
    return None if text is None else tuple(None if d == b"*" else int(d) for d in text.split(b","))


def deal_units(units: Sequence[Unit], consumers: int, rng: np.random.Generator | None) -> list[list[int]]:
    """Permute unit indices (``rng`` None = file order), then give each to the least-loaded consumer."""
    order = rng.permutation(len(units)) if rng is not None else np.arange(len(units))
    load = np.zeros(consumers, dtype=np.int64)
    dealt: list[list[int]] = [[] for _ in range(consumers)]
    for index in order:  # over row groups, not rows
        target = int(np.argmin(load))  # ties → lowest consumer id
        dealt[target].append(int(index))
        load[target] += units[index].num_rows
    return dealt


class ParquetStream(IterableDataset):
    """Rows of a parquet dataset as dicts of numpy values, sharded, shuffled and resumable.

    source: a ``pyarrow.dataset.Dataset`` or parquet path(s) (hive partitions understood).
    columns: projection (None = all); filter: a ``pyarrow.dataset`` expression, pushed down.
    rank / world_size: the distributed position (default: torch.distributed if initialised).
    transform: optional row dict → row dict, applied in the worker before the position is added.
    """

    def __init__(self, source: ds.Dataset | str | Path | Sequence[str | Path], columns: Sequence[str] | None = None,
                 filter: ds.Expression | None = None, *, seed: int = 0, shuffle: bool = True, shuffle_buffer: int = 1024,
                 batch_rows: int = 1024, rank: int | None = None, world_size: int | None = None,
                 transform: Callable[[dict[str, Any]], dict[str, Any]] | None = None, declared: bool = False):
        super().__init__()
        self.dataset = source if isinstance(source, ds.Dataset) else _open(source)
        self.columns = list(columns) if columns is not None else None
        if self.columns is not None:
            missing = [c for c in self.columns if c not in self.dataset.schema.names]
            if missing:
                raise SchemaError(f"ParquetStream: columns {missing} not in dataset (have {self.dataset.schema.names})")
        self.filter = filter
        self.seed = int(seed)
        self.shuffle = bool(shuffle)
        if shuffle_buffer < 1 or batch_rows < 1:
            raise ShapeError(f"ParquetStream: shuffle_buffer and batch_rows must be >= 1, got {shuffle_buffer}, {batch_rows}")
        self.shuffle_buffer = int(shuffle_buffer)
        self.batch_rows = int(batch_rows)
        if rank is None or world_size is None:
            dist = torch.distributed.is_available() and torch.distributed.is_initialized()
            rank = torch.distributed.get_rank() if dist else 0
            world_size = torch.distributed.get_world_size() if dist else 1
        if not 0 <= rank < world_size:
            raise ShapeError(f"ParquetStream: need 0 <= rank < world_size, got rank {rank}, world_size {world_size}")
        self.rank, self.world_size = int(rank), int(world_size)
        self.transform = transform
        self._nullable = {f.name for f in self.dataset.schema if f.nullable} if declared else set()
        self._shapes = {f.name: _declared_shape(f) for f in self.dataset.schema}
        self.units = self._list_units()
        self.epoch = 0
        self._skip: dict[int, int] = {}  # consumer → rows to skip (set by load_state_dict)
        self._consumed: dict[int, int] = {}  # consumer → rows the trainer consumed (set by record)
        self._num_workers: int | None = None

    @classmethod
    def from_table(cls, dataset, table: str, **kwargs) -> "ParquetStream":
        """A stream over a declared table of a :class:`clear_data.tables.Dataset` (schemas checked): its
        nullable columns come with ``__valid`` masks, its declared shapes fill null list rows."""
        return cls(dataset.scan(table), declared=True, **kwargs)

    def _list_units(self) -> list[Unit]:
        units = []
        for fragment in self.dataset.get_fragments(filter=self.filter):  # partition pruning
            for piece in fragment.split_by_row_group(filter=self.filter, schema=self.dataset.schema):  # statistics pruning
                info = piece.row_groups[0]
                units.append(Unit(piece, piece.path, info.id, info.num_rows))
        units.sort(key=lambda u: (u.path, u.row_group))
        return units

    @property
    def num_rows(self) -> int:
        """Rows of the kept row groups before row-level filtering (an upper bound with a filter)."""
        return sum(u.num_rows for u in self.units)

    # -- epochs and resume ------------------------------------------------------------------
    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch = int(epoch)
            self._skip, self._consumed = {}, {}

    def record(self, batch: dict[str, Any]) -> None:
        """Note the rows of a batch the training loop consumed (reads ``batch[POSITION_KEY]``, (B, 3))."""
        if POSITION_KEY not in batch:
            raise SchemaError(f"ParquetStream.record: batch has no {POSITION_KEY!r} (keys {sorted(batch)})")
        pos = np.asarray(batch[POSITION_KEY].cpu() if isinstance(batch[POSITION_KEY], torch.Tensor) else batch[POSITION_KEY])
        pos = pos.reshape(-1, 3)
        if len(pos):
            self._num_workers = int(pos[0, 2])
        for consumer, offset in zip(pos[:, 0].tolist(), pos[:, 1].tolist()):
            if offset + 1 > self._consumed.get(consumer, 0):
                self._consumed[consumer] = offset + 1

    def state_dict(self) -> dict[str, Any]:
        consumed = dict(self._skip)
        for consumer, n in self._consumed.items():
            consumed[consumer] = max(n, consumed.get(consumer, 0))
        return {"seed": self.seed, "epoch": self.epoch, "rank": self.rank, "world_size": self.world_size,
                "num_workers": self._num_workers, "consumed": {int(k): int(v) for k, v in sorted(consumed.items())}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["seed"] != self.seed or state["world_size"] != self.world_size or state["rank"] != self.rank:
            raise ShapeError(f"ParquetStream: state of seed {state['seed']}, rank {state['rank']}/{state['world_size']} "
                             f"cannot resume a stream of seed {self.seed}, rank {self.rank}/{self.world_size}")
        self.epoch = int(state["epoch"])
        self._skip = {int(k): int(v) for k, v in state["consumed"].items()}
        self._consumed = {}
        self._num_workers = state["num_workers"]

    # -- iteration --------------------------------------------------------------------------
    def consumer_units(self, consumer: int, consumers: int) -> list[Unit]:
        """The row groups, in reading order, one consumer reads this epoch."""
        rng = np.random.default_rng([self.seed, self.epoch]) if self.shuffle else None
        return [self.units[i] for i in deal_units(self.units, consumers, rng)[consumer]]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, num_workers = (info.id, info.num_workers) if info is not None else (0, 1)
        if self._skip and self._num_workers is not None and self._num_workers != num_workers:
            raise ShapeError(f"ParquetStream: resume state was saved with {self._num_workers} workers, now {num_workers}")
        consumer = self.rank * num_workers + worker
        consumers = self.world_size * num_workers
        skip = self._skip.get(consumer, 0)
        rows = self._shuffled(self._read(self.consumer_units(consumer, consumers)), consumer)
        position = np.array([consumer, 0, num_workers], dtype=np.int64)
        for offset, (cols, i) in enumerate(rows):
            if offset < skip:
                continue
            row = {name: values[i] for name, values in cols.items()}
            if self.transform is not None:
                row = self.transform(row)
            position[1] = offset
            row[POSITION_KEY] = position.copy()
            yield row

    def _read(self, units: list[Unit]) -> Iterator[tuple[dict[str, Any], int]]:
        """(columns of a record batch, row index) for every row of ``units``, in order."""
        for unit in units:
            batches = unit.fragment.to_batches(schema=self.dataset.schema, columns=self.columns, filter=self.filter,
                                               batch_size=self.batch_rows, use_threads=False)
            for batch in batches:
                cols = {}
                for name in batch.schema.names:
                    column = batch.column(name)
                    cols[name] = column_to_numpy(column, self._shapes.get(name))
                    if name in self._nullable:
                        cols[name + VALID_SUFFIX] = np.asarray(column.is_valid().to_numpy(zero_copy_only=False))
                for i in range(batch.num_rows):
                    yield cols, i

    def _shuffled(self, rows: Iterator[tuple[dict, int]], consumer: int) -> Iterator[tuple[dict, int]]:
        if not self.shuffle or self.shuffle_buffer == 1:
            yield from rows
            return
        rng = np.random.default_rng([self.seed, self.epoch, consumer])
        size = self.shuffle_buffer
        buffer: list[tuple[dict, int]] = []
        picks = rng.integers(0, size, _RANDOM_BLOCK)
        used = 0
        for row in rows:
            if len(buffer) < size:
                buffer.append(row)
                continue
            if used == _RANDOM_BLOCK:
                picks, used = rng.integers(0, size, _RANDOM_BLOCK), 0
            j = picks[used]
            used += 1
            yield buffer[j]
            buffer[j] = row
        for j in rng.permutation(len(buffer)):
            yield buffer[j]


def _open(source) -> ds.Dataset:
    paths = [str(p) for p in source] if isinstance(source, (list, tuple)) else str(source)
    try:
        dataset = ds.dataset(paths, format="parquet", partitioning="hive")
    except (FileNotFoundError, pa.ArrowInvalid) as exc:
        raise NoDataError(f"ParquetStream: cannot open parquet source {source}: {exc}") from exc
    return dataset
