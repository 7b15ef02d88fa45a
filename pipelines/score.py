"""``clear-data score``: PDM-score a parquet file of candidate trajectories.

Ingests the logs and builds the metric cache as needed (both resumable, so a second call reuses
them), scores every scene's candidates in one batched call, and writes the output file
atomically, validated against its declared schema. Malformed input fails before any work.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.errors import NoDataError
from clear_data.jobs import parallel_map
from clear_data.pdm.candidates import Candidates, check_known_scenes, read_candidates
from clear_data.pdm.evaluate import score_candidates
from clear_data.pdm.metric_cache import caches_from_table
from clear_data.tables import Dataset, load_schema, write_parquet
from pipelines import ingest, metric_cache

METRICS = {"pdms": ("navsim_v1", "scores_pdms", "pdms_navsim_v1.1")}
SCORE_COLUMNS = ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms", "progress_m")


@dataclass(frozen=True)
class ScoreConfig:
    candidates: Path
    out: Path
    navsim_logs: Path | None = None
    maps_root: Path | None = None
    dataset: Path | None = None  # reuse an ingested dataset (and its metric cache)
    workers: int = 1
    metric: str = "pdms"
    progress: bool = True


def default_dataset_dir(config: ScoreConfig) -> Path:
    """A cache dataset next to the output, keyed by the input folders."""
    key = hashlib.sha256(f"{Path(config.navsim_logs).resolve()}|{Path(config.maps_root).resolve()}".encode()).hexdigest()[:16]
    return Path(config.out).resolve().parent / ".clear_data_cache" / key


def prepare_dataset(config: ScoreConfig, version: str) -> Dataset:
    if config.dataset is not None:
        dataset = Dataset(config.dataset)
    elif config.navsim_logs is None or config.maps_root is None:
        raise NoDataError("score needs --navsim-logs and --maps-root, or --dataset")
    else:
        dataset = Dataset(default_dataset_dir(config))
        summary = ingest.run(ingest.IngestConfig(config.navsim_logs, config.maps_root, dataset.root,
                                                 workers=config.workers, progress=config.progress))
        if summary.failed:
            print(summary.render())
    return dataset


def _score_log(job: tuple[str, str, np.ndarray, Candidates], root: Path, table: str) -> list[tuple[np.ndarray, dict]]:
    """Scores of one log's candidates; ``rows`` index the full input file."""
    log, split, log_rows, candidates = job
    dataset = Dataset(root)
    out = []
    for cache in caches_from_table(dataset.read_shard(table, log, {"split": split})):
        rows = candidates.rows_of(cache.scene_token)
        if len(rows):
            scores = score_candidates(cache, candidates.poses[rows])
            rows = log_rows[rows]
            out.append((rows, {k: getattr(scores, k) for k in SCORE_COLUMNS}
                        | {"collision_step": scores.collision_step, "collision_token": scores.collision_token,
                           "ttc_step": scores.ttc_step, "off_road_step": scores.off_road_step}))
    return out


def _output_table(candidates: Candidates, results, errors: dict[str, str], metric_version: str) -> pa.Table:
    m = len(candidates)
    cols = {k: np.full(m, np.nan) for k in SCORE_COLUMNS}
    steps = {k: np.full(m, -1, dtype=np.int64) for k in ("collision_step", "ttc_step", "off_road_step")}
    token = np.full(m, "", dtype=object)
    valid = np.zeros(m, dtype=bool)
    for rows, values in results:
        for k in SCORE_COLUMNS:
            cols[k][rows] = values[k]
        for k in steps:
            steps[k][rows] = values[k]
        token[rows] = values["collision_token"]
        valid[rows] = True
    order = np.lexsort((candidates.candidate_id, candidates.scene_token.astype(str)))
    error = np.array([errors.get(t) for t in candidates.scene_token], dtype=object)
    data = {"scene_token": pa.array(candidates.scene_token[order].tolist(), pa.string()),
            "candidate_id": pa.array(candidates.candidate_id[order], pa.int64())}
    for k in SCORE_COLUMNS:
        data[k] = pa.array(cols[k][order], pa.float64(), mask=~valid[order])
    for k in ("collision_step", "collision_token", "ttc_step", "off_road_step"):
        if k == "collision_token":
            data[k] = pa.array([t or None for t in token[order]], pa.string())
        else:
            data[k] = pa.array(steps[k][order], pa.int64(), mask=steps[k][order] < 0)
    data["metric_version"] = pa.array([metric_version] * m, pa.string())
    data["valid"] = pa.array(valid[order], pa.bool_())
    data["error"] = pa.array(error[order].tolist(), pa.string())
    return pa.table(data)


def run(config: ScoreConfig) -> pa.Table:
    if config.metric not in METRICS:
        raise NoDataError(f"unknown metric {config.metric!r}; have {sorted(METRICS)}")
    version, out_table, metric_version = METRICS[config.metric]
    candidates = read_candidates(config.candidates)
    dataset = prepare_dataset(config, version)
    scenes = dataset.read("scenes", columns=["scene_token", "log_name", "split"]).to_pylist()
    check_known_scenes(candidates, {s["scene_token"] for s in scenes}, str(config.candidates))
    wanted = set(candidates.scene_token.tolist())
    logs = {s["log_name"]: s["split"] for s in scenes if s["scene_token"] in wanted}
    cache_summary = metric_cache.run(metric_cache.MetricCacheConfig(dataset.root, version, config.workers,
                                                                    frozenset(logs), config.progress))
    stage = metric_cache.stage_name(version)
    errors = {}
    if dataset.has_table("failures"):
        import pyarrow.dataset as ds

        for row in dataset.read("failures", filter=ds.field("stage") == stage).to_pylist():
            errors[row["scene_token"]] = row["error"]
    for r in cache_summary.failed:
        errors.update({s["scene_token"]: r.error for s in scenes if s["log_name"] == r.shard})
    cache_table = metric_cache.BUILDERS[version][2]
    failed_logs = {r.shard for r in cache_summary.failed}
    scene_log = {s["scene_token"]: s["log_name"] for s in scenes}
    row_log = np.array([scene_log[t] for t in candidates.scene_token], dtype=object)
    jobs = []
    for log in sorted(set(logs) - failed_logs):
        rows = np.flatnonzero(row_log == log)
        jobs.append((log, logs[log], rows, Candidates(candidates.scene_token[rows], candidates.candidate_id[rows], candidates.poses[rows])))
    per_log = parallel_map(_score_log, jobs, dataset.root, cache_table, workers=config.workers, desc="score",
                           unit="log", progress=config.progress) if jobs else []
    results = [item for chunk in per_log for item in chunk]
    del per_log
    table = _output_table(candidates, results, errors, metric_version)
    schema = load_schema(out_table)
    table = schema.conform(table, str(config.out))
    write_parquet(table, Path(config.out))
    return table
