"""The field's trajectory vocabularies read into one record: 2 Hz poses as scored, the source kept.

Planners that train a scorer on a fixed vocabulary ship it in one of a few layouts:

* GTRS / ZTRS / DriveSuprim ``traj_final/{K}.npy``: float32 (K, 40, 3) ``x, y, heading`` in the ego
  rear-axle frame at 10 Hz, t = 0.1 … 4.0 s. Their agents score and imitate rows 4, 9, …, 39
  (t = 0.5 … 4.0 s), so those rows are the 2 Hz poses kept here;
* WoTE / Hydra-style anchors ``trajectory_anchors_{K}.npy``: (K, 8, 3) at 2 Hz, t = 0.5 … 4.0 s;
* GoalFlow goal points ``cluster_points_{K}_.npy``: (K, 3), one pose per entry at t = 4 s
  (``Trajectory(point[None], TrajectorySampling(time_horizon=4.0, interval_length=4.0))`` in its
  ``run_dac_score.py``), kept with ``source_hz`` 0. Only their goal-DAC label is defined; ``poses``
  then holds a stand-in path (the straight line from the origin to the goal, for the stages that
  need 8 poses), which ``score-vocabulary`` does not score;
* any ``.npy`` of shape (K, 4·hz, 3), or a ``.parquet`` with a ``poses`` column of K rows of
  4·hz × [x, y, heading] (and optionally ``entry_id``, 0 … K−1, giving the row order).

Files are read through ``np.load(mmap_mode="r")`` / parquet record batches, ``CHUNK_ROWS`` rows at
a time, so a 16,384-entry file never sits in memory twice. Errors name the file and the row.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data.errors import ConfigError, ShapeError
from clear_data.tables.codecs import list_array_to_numpy

HORIZON_S = 4.0
SCORED_HZ = 2  # NAVSIM's 8 poses at 0.5 s
RATES = (2, 10)  # source rates the field ships
GOAL_HZ = 0  # source_hz of a goal-point vocabulary: one pose at t = 4 s
CHUNK_ROWS = 4096
MAX_ABS_HEADING = 2 * np.pi + 1e-6  # beyond this a heading is in degrees or unwrapped past a full turn


@dataclass(frozen=True)
class ImportedVocabulary:
    """A vocabulary file read and checked: row k of every array is entry k of the file."""

    poses: np.ndarray  # (K, 8, 3) 2 Hz (a goal-point vocabulary: the stand-in path)
    source_poses: np.ndarray  # (K, 4·hz, 3) at source_hz, float64 of what was read; goal points (K, 1, 3)
    source_hz: int  # 2, 10, or GOAL_HZ
    speed0: np.ndarray  # (K,) first source segment's length / its duration, m/s
    source: str  # "import:<file name>"

    def __len__(self) -> int:
        return len(self.poses)


def scored_rows(hz: int) -> np.ndarray:
    """Rows of a (4·hz)-pose source at t = 0.5, 1.0, …, 4.0 s: ``hz/2·k − 1`` for k = 1 … 8.  → (8,)"""
    step = hz // SCORED_HZ
    return step * np.arange(1, int(HORIZON_S * SCORED_HZ) + 1) - 1


def _rate(path: Path, num_poses: int, hz: int | None) -> int:
    """The source rate: ``hz`` if given (and consistent with the pose count), else inferred from it."""
    if hz is not None:
        if hz not in RATES:
            raise ConfigError(f"--hz must be one of {RATES}, got {hz}")
        if num_poses != int(HORIZON_S * hz):
            raise ShapeError(f"{path}: {num_poses} poses per entry, --hz {hz} over {HORIZON_S:g} s needs {int(HORIZON_S * hz)}")
        return hz
    for rate in RATES:
        if num_poses == int(HORIZON_S * rate):
            return rate
    raise ShapeError(f"{path}: {num_poses} poses per entry; expected 8 (2 Hz) or 40 (10 Hz) over {HORIZON_S:g} s")


def _check_chunk(path: Path, chunk: np.ndarray, first_row: int) -> None:
    finite = np.isfinite(chunk).all(axis=(1, 2))
    if not finite.all():
        raise ShapeError(f"{path}: row {first_row + int(np.argmin(finite))} has non-finite poses")
    wild = np.abs(chunk[..., 2]).max(axis=1) > MAX_ABS_HEADING
    if wild.any():
        row = first_row + int(np.argmax(wild))
        raise ShapeError(f"{path}: row {row} has a heading of {np.abs(chunk[row - first_row, :, 2]).max():.3f}; "
                         "headings must be radians within ±2π")


def _from_rows(path: Path, rows, k: int, num_poses: int, hz: int | None) -> ImportedVocabulary:
    """Assemble from ``rows``: an iterable of (first row, (n, T, 3) chunk) covering 0 … K−1 in order."""
    rate = _rate(path, num_poses, hz)
    if k < 1:
        raise ShapeError(f"{path}: no entries")
    source = np.empty((k, num_poses, 3), dtype=np.float64)  # (K, T, 3)
    for first, chunk in rows:
        chunk = np.asarray(chunk, dtype=np.float64)
        _check_chunk(path, chunk, first)
        source[first:first + len(chunk)] = chunk
    first_step = np.hypot(source[:, 0, 0], source[:, 0, 1])  # (K,) from the origin to the first pose
    return ImportedVocabulary(source[:, scored_rows(rate)], source, rate, first_step * rate, f"import:{path.name}")


def goal_stand_in(goals: np.ndarray) -> np.ndarray:
    """The straight line from the origin to each goal at t = 0.5 … 4 s (heading linear from 0).  (K, 3) → (K, 8, 3)"""
    goals = np.asarray(goals, dtype=np.float64)
    w = (np.arange(1, int(HORIZON_S * SCORED_HZ) + 1) / (HORIZON_S * SCORED_HZ))[None, :, None]  # (1, 8, 1)
    out = w * goals[:, None, :]
    out[:, -1] = goals  # the goal itself, exactly
    return out


def read_goal_points(path: Path, array: np.ndarray) -> ImportedVocabulary:
    """GoalFlow's (K, 3) goal points: x, y, heading at t = 4 s in the ego rear-axle frame."""
    k = len(array)
    if k < 1:
        raise ShapeError(f"{path}: no entries")
    goals = np.empty((k, 1, 3), dtype=np.float64)
    for start in range(0, k, CHUNK_ROWS):
        chunk = np.asarray(array[start:start + CHUNK_ROWS], dtype=np.float64)[:, None, :]
        _check_chunk(path, chunk, start)
        goals[start:start + len(chunk)] = chunk
    speed0 = np.hypot(goals[:, 0, 0], goals[:, 0, 1]) / HORIZON_S  # (K,) the mean speed to the goal
    return ImportedVocabulary(goal_stand_in(goals[:, 0]), goals, GOAL_HZ, speed0, f"import:{path.name}")


def read_npy(path: Path, hz: int | None = None) -> ImportedVocabulary:
    """A (K, T, 3) ``.npy`` (GTRS ``traj_final``, WoTE anchors, …) or (K, 3) goal points, memory-mapped, in chunks."""
    try:
        array = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ShapeError(f"{path}: not a numeric .npy file ({exc})") from None
    if array.ndim == 2 and array.shape[1] == 3 and np.issubdtype(array.dtype, np.number):
        if hz not in (None, GOAL_HZ):
            raise ShapeError(f"{path}: (K, 3) goal points have one pose at t = 4 s; --hz {hz} does not apply")
        return read_goal_points(path, array)
    if array.ndim != 3 or array.shape[2] != 3 or not np.issubdtype(array.dtype, np.number):
        raise ShapeError(f"{path}: expected a numeric (K, T, 3) array of x, y, heading or (K, 3) goal points, "
                         f"got {array.dtype} {array.shape}")
    k, t, _ = array.shape
    return _from_rows(path, ((s, array[s:s + CHUNK_ROWS]) for s in range(0, k, CHUNK_ROWS)), k, t, hz)


def read_parquet(path: Path, hz: int | None = None) -> ImportedVocabulary:
    """A parquet of K rows with ``poses`` (T × [x, y, heading]) and optionally ``entry_id`` (a permutation of 0 … K−1)."""
    import pyarrow.parquet as pq

    try:
        file = pq.ParquetFile(path)
    except (OSError, ValueError) as exc:
        raise ShapeError(f"{path}: not a parquet file ({exc})") from None
    names = file.schema_arrow.names
    if "poses" not in names:
        raise ShapeError(f"{path}: no 'poses' column (have {names})")
    k = file.metadata.num_rows
    order = None
    if "entry_id" in names:
        ids = file.read(columns=["entry_id"]).column("entry_id").to_numpy()
        if not np.array_equal(np.sort(ids), np.arange(k)):
            raise ShapeError(f"{path}: entry_id must be a permutation of 0 … {k - 1}")
        order = ids
    first = next(file.iter_batches(batch_size=1, columns=["poses"]), None) if k else None
    t = len(first.column("poses")[0].as_py() or ()) if first is not None else 0

    def rows():
        start = 0
        for batch in file.iter_batches(batch_size=CHUNK_ROWS, columns=["poses"]):
            chunk = list_array_to_numpy(batch.column("poses"), (t, 3), f"{path}: poses")
            yield start, chunk
            start += len(chunk)

    vocab = _from_rows(path, rows(), k, t, hz)
    if order is None:
        return vocab
    inverse = np.argsort(order)  # row i of the result is the file row whose entry_id is i
    return ImportedVocabulary(vocab.poses[inverse], vocab.source_poses[inverse], vocab.source_hz, vocab.speed0[inverse],
                              vocab.source)


READERS = {".npy": read_npy, ".parquet": read_parquet}


def read_vocabulary_file(path, hz: int | None = None) -> ImportedVocabulary:
    """The vocabulary in ``path`` (by suffix: ``.npy`` or ``.parquet``); ``hz``: its pose rate, inferred if None."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--import {path}: no such file")
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise ConfigError(f"--import {path}: unknown format {path.suffix!r}; expected one of {sorted(READERS)}")
    return reader(path, hz)


def upsample_to_10hz(poses: np.ndarray) -> np.ndarray:
    """2 Hz poses (K, 8, 3) → (K, 40, 3) at t = 0.1 … 4.0 s, linear from the origin (heading unwrapped).

    Rows 4, 9, …, 39 are the input poses exactly, so a GTRS agent that samples those rows sees
    the scored vocabulary. Used to write a GTRS ``traj_final`` file of a 2 Hz vocabulary.
    """
    poses = np.asarray(poses, dtype=np.float64)
    k = len(poses)
    knots = np.concatenate([np.zeros((k, 1, 3)), poses], axis=1)  # (K, 9, 3) t = 0, 0.5, …, 4
    knots[..., 2] = np.unwrap(knots[..., 2], axis=1)
    t_knot = np.arange(9) * 0.5
    t = np.arange(1, 41) * 0.1
    hi = np.clip(np.searchsorted(t_knot, t - 1e-9), 1, 8)  # (40,)
    w = ((t - t_knot[hi - 1]) / 0.5)[None, :, None]
    out = knots[:, hi - 1] + w * (knots[:, hi] - knots[:, hi - 1])  # (K, 40, 3)
    out[:, scored_rows(10)] = knots[:, 1:]  # exact, not 1 − w rounding
    out[..., 2] = np.arctan2(np.sin(out[..., 2]), np.cos(out[..., 2]))
    out[:, scored_rows(10), 2] = poses[..., 2]
    return out
