"""Candidate trajectories handed to the scorer: read from parquet and checked before any work."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from clear_data.errors import CandidateError

NUM_POSES = 8


@dataclass(frozen=True)
class Candidates:
    scene_token: np.ndarray  # (M,) str
    candidate_id: np.ndarray  # (M,) int64
    poses: np.ndarray  # (M, 8, 3) ego rear-axle frame, t = 0.5 … 4 s

    def __len__(self) -> int:
        return len(self.candidate_id)

    def rows_of(self, token: str) -> np.ndarray:
        return np.flatnonzero(self.scene_token == token)


def _label(tokens, ids, row: int) -> str:
    return f"row {row}: scene {tokens[row]}, candidate {ids[row]}"


def read_candidates(path: Path) -> Candidates:
    """Columns scene_token (string), candidate_id (int64), poses (list of 8 [x, y, heading])."""
    path = Path(path)
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise CandidateError(f"{path}: not a readable parquet file", [str(exc).splitlines()[0]]) from None
    missing = [c for c in ("scene_token", "candidate_id", "poses") if c not in schema.names]
    if missing:
        raise CandidateError(f"{path}: missing columns {missing} (have {schema.names})", missing)
    table = pq.read_table(path, columns=["scene_token", "candidate_id", "poses"])
    if table.column("scene_token").null_count or table.column("candidate_id").null_count:
        raise CandidateError(f"{path}: null scene_token or candidate_id", ["(nulls present)"])
    if not pa.types.is_integer(table.schema.field("candidate_id").type):
        raise CandidateError(f"{path}: candidate_id must be int64", [str(table.schema.field("candidate_id").type)])
    tokens = np.asarray(table.column("scene_token").cast(pa.string()).to_pylist(), dtype=object)
    ids = table.column("candidate_id").to_numpy().astype(np.int64)
    poses_col = table.column("poses").combine_chunks()
    bad = []
    lengths = pc.list_value_length(poses_col).fill_null(-1).to_numpy(zero_copy_only=False)  # (M,)
    inner = pc.list_flatten(poses_col)
    inner_bad = (pc.list_value_length(inner).fill_null(-1).to_numpy(zero_copy_only=False) != 3).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(np.maximum(lengths, 0))])[:-1]
    bad_inner = np.add.reduceat(np.append(inner_bad, 0), starts) * (lengths > 0) if len(lengths) else lengths
    for row in np.flatnonzero((lengths != NUM_POSES) | (bad_inner > 0)):
        bad.append(f"{_label(tokens, ids, row)}: poses must be {NUM_POSES} x [x, y, heading] (got {lengths[row]} poses)")
    if bad:
        raise CandidateError(f"{path}: wrong pose shape", bad)
    flat = pc.list_flatten(inner).to_numpy(zero_copy_only=False).astype(np.float64)
    poses = flat.reshape(len(ids), NUM_POSES, 3)
    finite = np.isfinite(poses).all(axis=(1, 2))
    for row in np.flatnonzero(~finite):
        pose = int(np.flatnonzero(~np.isfinite(poses[row]).all(axis=1))[0])
        bad.append(f"{_label(tokens, ids, row)}: pose {pose} is {poses[row, pose].tolist()} (NaN/inf)")
    if bad:
        raise CandidateError(f"{path}: non-finite poses", bad)
    order = np.lexsort((ids, tokens.astype(str)))
    dup = np.flatnonzero((tokens[order][1:] == tokens[order][:-1]) & (ids[order][1:] == ids[order][:-1]))
    for i in dup:
        bad.append(f"{_label(tokens, ids, order[i + 1])}: duplicate of row {order[i]}")
    if bad:
        raise CandidateError(f"{path}: duplicate (scene_token, candidate_id)", bad)
    return Candidates(tokens, ids, poses)


def check_known_scenes(candidates: Candidates, known: set[str], source: str) -> None:
    unknown = np.flatnonzero(~np.isin(candidates.scene_token.astype(str), np.asarray(sorted(known), dtype=str)))
    if len(unknown):
        rows = [f"{_label(candidates.scene_token, candidates.candidate_id, r)}: unknown scene token" for r in unknown]
        raise CandidateError(f"{source}: scene tokens not found in the dataset", rows)
