"""A submission: one trajectory per scene token (a planner's output), read and checked before any work.

Two files hold one: the ``submission`` table (``schemas/submission.toml``, what ``clear-data
plan`` writes: scene_token, poses 8 × [x, y, heading]) and a NAVSIM leaderboard pickle
(:mod:`clear_data.evaluation.navsim_pickle`). Both come back as a :class:`Submission`; anything
that cannot be scored — a wrong shape, a NaN pose, a duplicate or unknown token — is one
:class:`SubmissionError` naming the file, the scene and the field, raised before anything is read
from the dataset or written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from clear_data.errors import ShapeError, SubmissionError
from clear_data.pdm.scoring.candidates import Candidates
from clear_data.tables.files import write_parquet
from clear_data.tables.schema import load_schema

SUBMISSION = "submission"  # the table's schema name
NUM_POSES = 8  # NAVSIM's default TrajectorySampling(time_horizon=4, interval_length=0.5)
INTERVAL_S = 0.5
HORIZON_S = 4.0
_POSES_TYPE = pa.list_(pa.list_(pa.float64()))


@dataclass(frozen=True)
class Submission:
    """One trajectory per scene: ``poses[i]`` is scene ``scene_token[i]``'s, ego rear-axle frame, t = 0.5 … 4 s."""

    scene_token: np.ndarray  # (M,) str, unique
    poses: np.ndarray  # (M, 8, 3) float64, finite
    source: str = ""  # the file it was read from

    def __post_init__(self) -> None:
        tokens, poses = np.asarray(self.scene_token, dtype=object), np.asarray(self.poses, dtype=np.float64)
        if tokens.ndim != 1 or poses.shape != (len(tokens), NUM_POSES, 3):
            raise ShapeError(f"Submission: {len(tokens)} tokens need poses ({len(tokens)}, {NUM_POSES}, 3), got {poses.shape}")
        object.__setattr__(self, "scene_token", tokens)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return len(self.scene_token)

    def candidates(self) -> Candidates:
        """The scorer's input: candidate 0 of each scene (EC then pairs a scene with the preceding one's)."""
        return Candidates(self.scene_token, np.zeros(len(self), dtype=np.int64), self.poses)

    def table(self) -> pa.Table:
        """The ``submission`` table, rows in token order, validated against its schema."""
        order = np.argsort(self.scene_token.astype(str), kind="stable")
        poses = pa.array(self.poses[order].tolist(), _POSES_TYPE)
        data = pa.table({"scene_token": pa.array(self.scene_token[order].tolist(), pa.string()), "poses": poses})
        schema = load_schema(SUBMISSION)
        schema.check_shapes(data, self.source or SUBMISSION)
        return schema.conform(data, self.source or SUBMISSION)


def write_submission(submission: Submission, path: Path) -> None:
    """``submission`` as a ``submission`` table (atomic: a reader sees the old file or the whole new one)."""
    write_parquet(submission.table(), Path(path))


def checked_submission(path, tokens, poses: np.ndarray) -> Submission:
    """Tokens (M,) and poses (M, 8, 3) read from ``path``, refused with the first bad row named."""
    tokens = np.asarray(tokens, dtype=object)
    if not len(tokens):
        raise SubmissionError(path, "holds no trajectories")
    finite = np.isfinite(poses).all(axis=(1, 2))
    bad = np.flatnonzero(~finite)
    if len(bad):
        row = int(bad[0])
        pose = int(np.flatnonzero(~np.isfinite(poses[row]).all(axis=1))[0])
        raise SubmissionError(path, f"pose {pose} (t = {(pose + 1) * INTERVAL_S:g} s) is {poses[row, pose].tolist()}: "
                                    "poses must be finite", tokens[row], "poses", len(bad) - 1)
    order = np.argsort(tokens.astype(str), kind="stable")
    dup = np.flatnonzero(tokens[order][1:] == tokens[order][:-1])
    if len(dup):
        raise SubmissionError(path, "appears more than once (one trajectory per scene)", tokens[order][dup[0]], "scene_token",
                              len(dup) - 1)
    return Submission(tokens, poses, str(path))


def check_known(submission: Submission, known: set[str], dataset: str) -> None:
    """Every token is a scene of the dataset; the first unknown one is named."""
    unknown = [t for t in submission.scene_token if t not in known]
    if unknown:
        raise SubmissionError(submission.source, f"unknown scene token: not a scene of dataset {dataset}", unknown[0],
                              "scene_token", len(unknown) - 1)


def read_submission_table(path: Path) -> Submission:
    """The ``submission`` table at ``path`` (float32 poses are widened, as NAVSIM's scorer does; extra columns ignored)."""
    path = Path(path)
    try:
        names = pq.read_schema(path).names
    except (OSError, pa.ArrowInvalid) as exc:
        raise SubmissionError(path, f"not a readable parquet file ({str(exc).splitlines()[0]})") from None
    for column in ("scene_token", "poses"):
        if column not in names:
            raise SubmissionError(path, f"missing column (schemas/submission.toml: scene_token, poses; have {names})",
                                  field=column)
    table = pq.read_table(path, columns=["scene_token", "poses"])
    tokens_col = table.column("scene_token")
    if not (pa.types.is_string(tokens_col.type) or pa.types.is_large_string(tokens_col.type)):
        raise SubmissionError(path, f"type {tokens_col.type}, declared string", field="scene_token")
    if tokens_col.null_count:
        row = int(np.flatnonzero(tokens_col.is_null().to_numpy(zero_copy_only=False))[0])
        raise SubmissionError(path, f"null token in row {row}", field="scene_token", more=tokens_col.null_count - 1)
    tokens = np.asarray(tokens_col.cast(pa.string()).to_pylist(), dtype=object)
    try:
        poses_col = table.column("poses").cast(_POSES_TYPE).combine_chunks()
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raise SubmissionError(path, f"type {table.column('poses').type}, declared list<list<float64>> (8 x [x, y, heading])",
                              field="poses") from None
    lengths = pc.list_value_length(poses_col).fill_null(-1).to_numpy(zero_copy_only=False)  # (M,) poses per row
    inner = pc.list_flatten(poses_col)
    widths = pc.list_value_length(inner).fill_null(-1).to_numpy(zero_copy_only=False)  # values per pose
    starts = np.concatenate([[0], np.cumsum(np.maximum(lengths, 0))])
    wrong = np.flatnonzero(lengths != NUM_POSES)
    if not len(wrong):
        wrong = np.flatnonzero((widths.reshape(-1, NUM_POSES) != 3).any(axis=1))
    if len(wrong):
        row = int(wrong[0])
        got = "null" if lengths[row] < 0 else f"{lengths[row]} poses of widths {sorted(set(widths[starts[row]:starts[row + 1]].tolist()))}"
        raise SubmissionError(path, f"poses must be {NUM_POSES} x [x, y, heading], got {got}", tokens[row], "poses",
                              len(wrong) - 1)
    flat = pc.list_flatten(inner)
    if flat.null_count:
        values = flat.is_null().to_numpy(zero_copy_only=False).reshape(len(tokens), NUM_POSES * 3).any(axis=1)
        raise SubmissionError(path, "null pose value", tokens[int(np.flatnonzero(values)[0])], "poses", int(values.sum()) - 1)
    poses = flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(len(tokens), NUM_POSES, 3)
    return checked_submission(path, tokens, poses)


def read_submission(path: Path) -> Submission:
    """A submission table (parquet) or a NAVSIM submission pickle, told apart by their first bytes."""
    from clear_data.evaluation.navsim_pickle import read_navsim_submission

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise SubmissionError(path, f"cannot open ({exc.strerror})") from None
    if head == b"PAR1":
        return read_submission_table(path)
    if head[:1] == b"\x80":  # pickle protocol 2+
        return read_navsim_submission(path)
    raise SubmissionError(path, "neither a parquet submission table nor a NAVSIM submission pickle")
