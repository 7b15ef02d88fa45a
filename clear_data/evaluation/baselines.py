"""The bounds a planner is reported against, as submissions of the same scenes: the expert future, the
PDM-Closed reference, constant velocity, and the oracle best candidate of a generator's pools.

Each is built from the tables alone, so it is scored by exactly the code that scores the planner.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

from clear_data.errors import NoDataError
from clear_data.evaluation.submission import Submission
from clear_data.geometry import absolute_to_relative
from clear_data.pdm.versions import metric_version
from clear_data.pools.baselines import constant_velocity
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy

CLOSED_STEPS = np.arange(5, 41, 5)  # PDM-Closed's 10 Hz reference at t = 0.5 … 4.0 s


def _scenes(dataset: Dataset, tokens: list[str], columns: list[str]):
    table = dataset.read("scenes", columns=["scene_token", *columns], filter=ds.field("scene_token").isin(tokens))
    return table.sort_by("scene_token")


def expert_submission(dataset: Dataset, tokens: list[str]) -> Submission:
    table = _scenes(dataset, tokens, ["future_poses"])
    return Submission(table.column("scene_token").to_pylist(),
                      list_array_to_numpy(table.column("future_poses"), (8, 3), "scenes.future_poses"), "expert")


def constant_velocity_submission(dataset: Dataset, tokens: list[str]) -> Submission:
    table = _scenes(dataset, tokens, ["ego_velocity"])
    speed = np.linalg.norm(list_array_to_numpy(table.column("ego_velocity"), (2,), "scenes.ego_velocity"), axis=-1)
    return Submission(table.column("scene_token").to_pylist(), constant_velocity(speed), "constant-velocity")


def pdm_closed_submission(dataset: Dataset, tokens: list[str], metric: str = "pdms") -> Submission:
    """PDM-Closed's reference trajectory (from the metric cache) at NAVSIM's 8 poses, as its agent submits it."""
    version = metric_version(metric)
    if not dataset.has_table(version.cache_table):
        raise NoDataError(f"{dataset.root}: no {version.cache_table}; run `{version.cache_stage.command}` first")
    table = dataset.read(version.cache_table, columns=["scene_token", "ego_rear_axle", "pdm_closed_poses"],
                         filter=ds.field("scene_token").isin(tokens)).sort_by("scene_token")
    origin = list_array_to_numpy(table.column("ego_rear_axle"), (3,), f"{version.cache_table}.ego_rear_axle")
    closed = list_array_to_numpy(table.column("pdm_closed_poses"), (51, 3), f"{version.cache_table}.pdm_closed_poses")
    return Submission(table.column("scene_token").to_pylist(), absolute_to_relative(closed[:, CLOSED_STEPS], origin[:, None]), "pdm-closed")


def oracle_submission(dataset: Dataset, tokens: list[str], generator: str, metric: str = "pdms",
                      schemes: dict[str, int] | None = None) -> Submission:
    """Per scene the pool candidate of ``generator`` with the best ``metric`` (first on ties): best-of-pool over every
    scheme, or — with ``schemes`` (token → scheme id) — over the candidates of that scene's scheme only: the best a
    planner could have picked from the pool it chose."""
    table = dataset.scan("candidates").to_table(columns=["scene_token", "scheme_id", "candidate_index", "poses", metric],
                                                filter=(ds.field("generator") == generator)
                                                & ds.field("scene_token").isin(tokens))
    if schemes is not None:
        chosen = np.array([schemes.get(t, -1) for t in table.column("scene_token").to_pylist()], dtype=np.int64)
        table = table.filter(pa.array(table.column("scheme_id").to_numpy() == chosen))
    found = set(table.column("scene_token").to_pylist())
    if not table.num_rows or len(found) < len(set(tokens)):
        missing = sorted(set(tokens) - found)
        raise NoDataError(f"{dataset.root}: no {generator} candidates for {len(missing)} of these scenes (e.g. "
                          f"{missing[:2]}); run `clear-data pools --generator {generator}` on their logs first")
    table = table.take(pc.sort_indices(table, [("scene_token", "ascending"), (metric, "descending"),
                                               ("scheme_id", "ascending"), ("candidate_index", "ascending")]))
    token = np.asarray(table.column("scene_token").to_pylist(), dtype=object)
    first = np.flatnonzero(np.r_[True, token[1:] != token[:-1]])
    best = table.take(first)
    return Submission(best.column("scene_token").to_pylist(),
                      list_array_to_numpy(best.column("poses"), (8, 3), "candidates.poses"), f"oracle:{generator}")
