"""``clear-data score``: PDM-score a parquet file of candidate trajectories.

Ingests the logs and builds the metric cache as needed (both resumable, so a second call reuses
them), scores every scene's candidates in one batched call, and writes the output file
atomically, validated against its declared schema. Malformed input fails before any work.
``--metric pdms`` is NAVSIM v1.1; ``--metric epdms`` is the NAVSIM v2 one-stage EPDMS.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds

from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import parallel_map
from clear_data.pdm.scoring.candidates import Candidates, check_known_scenes, read_candidates
from clear_data.pdm.scoring.evaluate import score_candidates
from clear_data.pdm.scoring.evaluate_v2 import previous_frame, score_candidates_v2, with_extended_comfort
from clear_data.pdm.cache.metric_cache import caches_from_table
from clear_data.pdm.cache.metric_cache_v2 import caches_v2_from_table
from clear_data.tables import Dataset, load_schema, write_parquet
from pipelines import ingest, metric_cache

STEP_COLUMNS = ("collision_step", "ttc_step", "off_road_step")


@dataclass(frozen=True)
class Metric:
    cache_version: str
    read_caches: object  # metric-cache table → records
    output_table: str  # declared schema of the output file
    metric_version: str
    scores: tuple[str, ...]  # float columns
    steps: tuple[str, ...] = STEP_COLUMNS


METRICS = {
    "pdms": Metric("navsim_v1", caches_from_table, "scores_pdms", "pdms_navsim_v1.1",
                   ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms", "progress_m")),
    "epdms": Metric("navsim_v2", caches_v2_from_table, "scores_epdms", "epdms_navsim_v2_one_stage",
                    ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms", "progress_m"),
                    STEP_COLUMNS + ("red_light_step",)),
}


@dataclass(frozen=True)
class ScoreConfig:
    candidates: Path
    out: Path
    navsim_logs: Path | None = None
    maps_root: Path | None = None
    dataset: Path | None = None  # reuse an ingested dataset (and its metric cache)
    workers: int = 1
    metric: str = "pdms"
    human_filter: bool = True  # epdms only
    ec_pairs: str | None = None  # epdms only: "same-id" pairs candidate k with candidate k of the preceding scene
    progress: bool = True

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ConfigError(f"--metric must be one of {sorted(METRICS)}, got {self.metric!r}")
        if self.ec_pairs not in (None, "same-id"):
            raise ConfigError(f"--ec-pairs must be 'same-id', got {self.ec_pairs!r}")
        if self.metric != "epdms" and (self.ec_pairs or not self.human_filter):
            raise ConfigError("--ec-pairs and --human-filter apply to --metric epdms only")


def default_dataset_dir(config: ScoreConfig) -> Path:
    """A cache dataset next to the output, keyed by the input folders."""
    key = hashlib.sha256(f"{Path(config.navsim_logs).resolve()}|{Path(config.maps_root).resolve()}".encode()).hexdigest()[:16]
    return Path(config.out).resolve().parent / ".clear_data_cache" / key


def prepare_dataset(config: ScoreConfig) -> Dataset:
    if config.dataset is not None:
        return Dataset(config.dataset)
    if config.navsim_logs is None or config.maps_root is None:
        raise NoDataError("score needs --navsim-logs and --maps-root, or --dataset")
    dataset = Dataset(default_dataset_dir(config))
    summary = ingest.run(ingest.IngestConfig(config.navsim_logs, config.maps_root, dataset.root,
                                             workers=config.workers, progress=config.progress))
    if summary.failed:
        print(summary.render())
    return dataset


@dataclass(frozen=True)
class LogJob:
    log: str
    split: str
    rows: np.ndarray  # rows of the input file
    candidates: Candidates
    prev_scene: dict[str, str]  # scene → preceding adjacent scene (EC pairing)


def _score_log(job: LogJob, root: Path, config: ScoreConfig) -> list[tuple[np.ndarray, dict]]:
    """Columns of one log's candidates; the returned rows index the input file."""
    metric = METRICS[config.metric]
    table = metric_cache.BUILDERS[metric.cache_version][2]
    caches = metric.read_caches(Dataset(root).read_shard(table, job.log, {"split": job.split}))
    scored = {}
    for cache in caches:  # scenes in time order within the log
        token = cache.core.scene_token if config.metric == "epdms" else cache.scene_token
        rows = job.candidates.rows_of(token)
        if not len(rows):
            continue
        poses, ids = job.candidates.poses[rows], job.candidates.candidate_id[rows]
        if config.metric == "pdms":
            scores = score_candidates(cache, poses)
        else:
            scores = score_candidates_v2(cache, poses, human_filter=config.human_filter)
            prev = job.prev_scene.get(token)
            if config.ec_pairs == "same-id" and prev in scored:
                prev_scores, prev_ids = scored[prev][1], scored[prev][2]
                scores = with_extended_comfort(scores, previous_frame(prev_scores, prev_ids, ids))
        scored[token] = (job.rows[rows], scores, ids)
    out = []
    for rows, scores, _ in scored.values():
        values = {k: getattr(scores, k) for k in metric.scores + metric.steps}
        values["collision_token"] = scores.collision_token
        out.append((rows, values))
    return out


def _output_table(candidates: Candidates, results, errors: dict[str, str], metric: Metric) -> pa.Table:
    m = len(candidates)
    floats = {k: np.full(m, np.nan) for k in metric.scores}
    steps = {k: np.full(m, -1, dtype=np.int64) for k in metric.steps}
    token = np.full(m, "", dtype=object)
    valid = np.zeros(m, dtype=bool)
    for rows, values in results:
        for k in floats:
            floats[k][rows] = values[k]
        for k in steps:
            steps[k][rows] = values[k]
        token[rows] = values["collision_token"]
        valid[rows] = True
    order = np.lexsort((candidates.candidate_id, candidates.scene_token.astype(str)))
    data = {"scene_token": pa.array(candidates.scene_token[order].tolist(), pa.string()),
            "candidate_id": pa.array(candidates.candidate_id[order], pa.int64())}
    for k in metric.scores:
        data[k] = pa.array(floats[k][order], pa.float64(), mask=~valid[order])  # ec: NaN when absent (NAVSIM)
    for k in metric.steps:
        data[k] = pa.array(steps[k][order], pa.int64(), mask=steps[k][order] < 0)
        if k == "collision_step":
            data["collision_token"] = pa.array([t or None for t in token[order]], pa.string())
    data["metric_version"] = pa.array([metric.metric_version] * m, pa.string())
    data["valid"] = pa.array(valid[order], pa.bool_())
    data["error"] = pa.array([errors.get(t) for t in candidates.scene_token[order]], pa.string())
    return pa.table(data)


def run(config: ScoreConfig) -> pa.Table:
    metric = METRICS[config.metric]
    candidates = read_candidates(config.candidates)
    dataset = prepare_dataset(config)
    scenes = dataset.read("scenes", columns=["scene_token", "log_name", "split", "prev_scene_token"]).to_pylist()
    check_known_scenes(candidates, {s["scene_token"] for s in scenes}, str(config.candidates))
    wanted = set(candidates.scene_token.tolist())
    logs = {s["log_name"]: s["split"] for s in scenes if s["scene_token"] in wanted}
    summary = metric_cache.run(metric_cache.MetricCacheConfig(dataset.root, metric.cache_version, config.workers,
                                                              frozenset(logs), config.progress))
    failed_logs = {r.shard: r.error for r in summary.failed}
    errors = {s["scene_token"]: failed_logs[s["log_name"]] for s in scenes if s["log_name"] in failed_logs}
    if dataset.has_table("failures"):
        stage = metric_cache.stage_name(metric.cache_version)
        errors.update({r["scene_token"]: r["error"] for r in dataset.read("failures", filter=ds.field("stage") == stage).to_pylist()})
    scene_log = {s["scene_token"]: s["log_name"] for s in scenes}
    row_log = np.array([scene_log[t] for t in candidates.scene_token], dtype=object)
    prev_scene = {s["scene_token"]: s["prev_scene_token"] for s in scenes if s["prev_scene_token"]}
    jobs = []
    for log in sorted(set(logs) - set(failed_logs)):
        rows = np.flatnonzero(row_log == log)
        subset = Candidates(candidates.scene_token[rows], candidates.candidate_id[rows], candidates.poses[rows])
        jobs.append(LogJob(log, logs[log], rows, subset, prev_scene))
    per_log = parallel_map(_score_log, jobs, dataset.root, config, workers=config.workers, desc="score",
                           unit="log", progress=config.progress)
    results = [item for chunk in per_log for item in chunk]
    table = load_schema(metric.output_table).conform(_output_table(candidates, results, errors, metric), str(config.out))
    write_parquet(table, Path(config.out))
    return table
