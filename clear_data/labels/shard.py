"""The score-vocabulary stage on one log: every scene × every vocabulary entry, written in parts.

A log's scenes are scored in time order (EC compares a scene with the preceding adjacent one,
whose frame is the only state carried between scenes) and written ``scenes_per_file`` at a time
as part files of the setting's partition, staged until the whole log is done, then committed
with the shard's marker. A scene that cannot be scored (no metric-cache row, a named error)
becomes a ``failures`` row (stage ``score_vocabulary``), EC of the next scene is then NaN, and the
log goes on.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass

import numpy as np

from clear_data.errors import ClearDataError, SceneError
from clear_data.jobs import SceneFailure, ShardResult, failures_table
from clear_data.labels.score import CHUNK, ec_reference, score_entries, score_goals
from clear_data.labels.settings import LabelSettings
from clear_data.labels.table import STAGE, TABLE, scores_table
from clear_data.pdm.cache.table import caches_from_table
from clear_data.tables import Dataset
from clear_data.trajectory.experts import read_log_experts
from clear_data.trajectory.imports import GOAL_HZ
from clear_data.trajectory.tables import read_source_poses, read_vocabulary


@dataclass(frozen=True)
class LabelPlan:
    """What every log task needs; picklable (loky, Ray)."""

    settings: LabelSettings
    vocabulary_size: int
    vocabulary_digest: str  # content digest of the vocabulary shard, recorded in every row
    scenes_per_file: int = 64  # K = 8192: ~55 MB of rows per part in memory
    chunk: int = CHUNK

    @property
    def setting(self) -> str:
        return self.settings.name(self.vocabulary_size)


def part_name(log: str, part: int) -> str:
    return f"{log}__part{part:05d}"


def _scene_order(dataset: Dataset, cache_table: str, split: str, log: str):
    """The log's metric-cache rows (arrow), token → row, and its tokens in time order ({} / [] without a cache file)."""
    if not dataset.shard_path(cache_table, log, {"split": split}).is_file():
        return None, {}, []
    table = dataset.read_shard(cache_table, log, {"split": split})
    tokens = table.column("scene_token").to_pylist()
    order = np.argsort(table.column("time_us").to_numpy(), kind="stable")
    return table, {t: i for i, t in enumerate(tokens)}, [tokens[i] for i in order]


def scored_poses(dataset: Dataset, k: int) -> tuple[np.ndarray, int]:
    """The entries as scored and their rate: a 10 Hz source's own 40 poses, a goal-point vocabulary's goals
    (K, 1, 3), else the 2 Hz poses (K, 8, 3)."""
    source, hz = read_source_poses(dataset, k)
    if hz in (10, GOAL_HZ):
        return source, hz
    return read_vocabulary(dataset, k).poses, 2


def label_log(shard: str, dataset: Dataset, log: str, split: str, plan: LabelPlan, inputs: dict, progress) -> ShardResult:
    """Labels of one log's scenes under ``plan``, committed part by part with the shard's marker."""
    cpu_start = time.process_time()
    settings, k = plan.settings, plan.vocabulary_size
    version = settings.version
    poses, hz = scored_poses(dataset, k)
    experts = read_log_experts(dataset, split, log)
    scenes = dataset.read_shard("scenes", log, {"split": split}, columns=["scene_token", "prev_scene_token"])
    preceding = dict(zip(scenes.column("scene_token").to_pylist(), scenes.column("prev_scene_token").to_pylist()))
    table, index, tokens = _scene_order(dataset, version.cache_table, split, log)
    failures = [SceneFailure(t, SceneError(t, f"no {version.cache_table} row (see failures, stage {version.cache_table})"))
                for t in sorted(set(experts) - set(index))]
    for _ in failures:
        progress(1)
    writer = dataset.begin(STAGE.name, shard)
    previous_token, previous = None, None
    scored = 0
    for part, start in enumerate(range(0, len(tokens), plan.scenes_per_file)):
        chunk = tokens[start:start + plan.scenes_per_file]
        caches = {c.scene_token: c for c in caches_from_table(table.take([index[t] for t in chunk]))}
        rows = []
        for token in chunk:
            adjacent = previous if previous_token is not None and preceding.get(token) == previous_token else None
            try:
                if hz == GOAL_HZ:
                    labels, frames = score_goals(settings, caches[token], poses), None
                else:
                    labels, frames = score_entries(settings, caches[token], poses, experts.get(token, (None,))[0],
                                                   previous=adjacent, previous_scene=previous_token, chunk=plan.chunk)
                rows.append(labels)
                previous_token, previous = token, (ec_reference(settings, frames, k) if frames else None)
            except ClearDataError as exc:  # recorded; the next scene has no EC partner
                failures.append(SceneFailure(token, exc))
                previous_token, previous = None, None
            progress(1)
        if rows:
            writer.write(TABLE, scores_table(rows, log, settings, k, plan.vocabulary_digest, hz),
                         {"split": split, "setting": plan.setting}, part_name(log, part))
            scored += len(rows)
    writer.write("failures", failures_table(shard, failures), {"stage": STAGE.name})
    writer.commit(inputs, {"scenes": scored, "failed": len(failures), "setting": plan.setting, "log": log})
    return ShardResult(shard, "done", rows={TABLE: scored, "failures": len(failures)},
                       extra={"scenes": scored, "failed": len(failures), "entries": scored * k,
                              "cpu_s": time.process_time() - cpu_start,
                              "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})
