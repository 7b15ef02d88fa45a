"""Arrow ↔ numpy for the shapes the tables hold, without Python loops over rows."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from clear_data.errors import ShapeError


def nested(values: np.ndarray, dtype: pa.DataType) -> pa.Array:
    """(N, a, b, …) numpy → list<list<…>> Arrow."""
    values = np.ascontiguousarray(values)
    flat = pa.array(values.reshape(-1), type=dtype)
    for size in reversed(values.shape[1:]):
        n = len(flat) // size
        flat = pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * size), flat)
    return flat


def list_array_to_numpy(column: pa.ChunkedArray | pa.Array, shape: tuple[int, ...], where: str) -> np.ndarray:
    """A (nested) list column of fixed inner lengths → (N, *shape) float64."""
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(array)
    values = array
    for _ in shape:
        values = values.flatten()
    flat = values.to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if flat.size != n * int(np.prod(shape)):
        raise ShapeError(f"{where}: expected {n} rows of shape {shape}, got {flat.size} values")
    return flat.reshape((n, *shape))


def object_array(values) -> np.ndarray:
    """A 1-D numpy object array of ``values`` (strings, geometries), even when they are sequences themselves."""
    out = np.empty(len(values), dtype=object)
    out[:] = list(values)
    return out


def step_column(steps: np.ndarray) -> pa.Array:
    """int64 steps, null where absent (-1 or non-finite)."""
    steps = np.asarray(steps, dtype=np.float64)
    missing = ~np.isfinite(steps) | (steps < 0)
    return pa.array(np.where(missing, 0, steps).astype(np.int64), pa.int64(), mask=missing)
