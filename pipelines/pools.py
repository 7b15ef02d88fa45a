"""Pools stage: per scene, candidates of every scheme k = (α, N), PDM-scored, with scheme
statistics and k_opt → tables ``candidates``, ``schemes``, ``labels`` (one task per log).

Needs ingest, the metric cache of each metric computed (v1 for pdms, v2 for epdms), the PCA basis
(drift-pca) and the positives stage. A log's scenes are processed in part files of
``scenes_per_file`` scenes, which bounds a worker's memory; the log is complete when its done
marker records the same configuration and scene selection. A rerun redoes any other log from
scratch (its old part files are removed first), so a job killed at any moment and rerun ends with
the same bytes as an uninterrupted run. A scene that cannot be pooled (no metric cache row, no
positive set, a named error while generating or scoring) becomes a ``failures`` row (stage
``pools``) and the log goes on; a log whose inputs are missing fails alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from clear_data.errors import ClearDataError, ConfigError, NoDataError, SceneError
from clear_data.jobs import (
    BACKENDS,
    JobSummary,
    SceneFailure,
    ShardResult,
    failures_table,
    run_shards,
)
from clear_data.pdm.cache.table import caches_from_table
from clear_data.pdm.versions import MetricVersion
from clear_data.pools.generator import (
    Generator,
    GeneratorScene,
    build_generator,
    generator_spec,
)
from clear_data.pools.labels import KOptRule
from clear_data.pools.metrics import pool_versions
from clear_data.pools.pool import build_pool
from clear_data.pools.schemes import SchemeGrid
from clear_data.pools.tables import (
    candidates_table,
    labels_table,
    rule_label,
    schemes_table,
)
from clear_data.positives.table import load_positives
from clear_data.tables import Dataset, load_schema

STAGE = "pools"
TABLES = ("candidates", "schemes", "labels")
PART = ".part"  # part files: <log>.part00000.parquet
EXIT_HOOK = "CLEAR_DATA_POOLS_EXIT_AFTER_PARTS"  # tests: hard-exit after this many part files (a kill)
_parts_written = 0

# README / demo queries over the pool tables (duckdb views of `clear-data sql`)
EXAMPLE_SQL = {
    "pdms_by_alpha_and_n": """
SELECT n, alpha, count(*) AS candidates, round(avg(pdms), 4) AS mean_pdms, round(max(pdms), 4) AS best_pdms,
       round(avg(pdms_ep), 4) AS mean_ep
FROM candidates GROUP BY n, alpha ORDER BY n, alpha""",
    "k_opt_histogram": """
SELECT k_opt, k_opt_alpha AS alpha, k_opt_n AS n, count(*) AS scenes,
       round(count(*) / sum(count(*)) OVER (), 3) AS share
FROM labels GROUP BY ALL ORDER BY k_opt""",
    "infractions_by_scheme": """
SELECT scheme_id, alpha, n,
       round(avg(CAST(pdms_nc = 0 AS INT)), 4) AS at_fault_collision,
       round(avg(CAST(pdms_nc = 0.5 AS INT)), 4) AS static_collision,
       round(avg(CAST(pdms_dac = 0 AS INT)), 4) AS off_road,
       round(avg(CAST(pdms_ttc = 0 AS INT)), 4) AS ttc_violation,
       round(avg(CAST(pdms_comfort = 0 AS INT)), 4) AS uncomfortable,
       round(avg(CAST(pdms_ddc < 1 AS INT)), 4) AS against_traffic
FROM candidates GROUP BY ALL ORDER BY scheme_id""",
    "expert_beats_all": """
SELECT scene_token, round(expert_pdms, 4) AS expert_pdms, round(pdms_best, 4) AS best_candidate, num_positives
FROM labels WHERE expert_pdms > pdms_best ORDER BY expert_pdms - pdms_best DESC""",
}


@dataclass(frozen=True)
class PoolsConfig:
    """Defaults live in pipelines/configs/pools.toml; use :meth:`from_toml` to read them."""

    dataset: Path
    generator: str = "drift-pca"
    generator_params: dict[str, Any] = field(default_factory=dict)
    grid: SchemeGrid = field(default_factory=SchemeGrid)
    metrics: str = "pdms"  # pdms | epdms | both
    label_metric: str = ""  # "" = pdms when computed, else epdms
    rule: KOptRule = field(default_factory=KOptRule)
    seed: int = 0
    human_filter: bool = True
    scenes_per_file: int = 16
    scenes: str | None = None  # SQL WHERE clause over the scenes table (duckdb)
    workers: int = 1
    backend: str = "loky"  # loky | ray
    progress: bool = True
    figures_dir: Path | None = None  # write BEV PNGs and a summary PNG here
    figure_scenes: int = 4

    def __post_init__(self) -> None:
        pool_versions(self.metrics)  # a named error for an unknown choice
        if self.label_metric and self.label_metric not in self.computed:
            raise ConfigError(f"label_metric {self.label_metric!r} is not computed with --metrics {self.metrics}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.scenes_per_file < 1 or self.workers < 1:
            raise ConfigError(f"scenes_per_file and workers must be >= 1, got {self.scenes_per_file}, {self.workers}")

    @property
    def computed(self) -> tuple[str, ...]:
        return tuple(v.name for v in pool_versions(self.metrics))

    @property
    def labelled_by(self) -> str:
        return self.label_metric or self.computed[0]

    @classmethod
    def from_toml(cls, dataset: Path, path: Path | None = None, **overrides) -> "PoolsConfig":
        """Defaults from ``path`` (default pipelines/configs/pools.toml); ``None`` overrides are ignored."""
        text = Path(path).read_text() if path else resources.files("pipelines").joinpath("configs/pools.toml").read_text()
        raw = tomllib.loads(text)
        generator = overrides.get("generator") or raw.get("generator", "drift-pca")
        values = dict(
            generator=generator,
            generator_params=dict(raw.get("generators", {}).get(generator, {})),
            grid=SchemeGrid(**raw.get("grid", {})),
            metrics=raw.get("metrics", "pdms"),
            label_metric=raw.get("label_metric", ""),
            rule=KOptRule(**raw.get("k_opt", {})),
            seed=int(raw.get("seed", 0)),
            human_filter=bool(raw.get("human_filter", True)),
            scenes_per_file=int(raw.get("scenes_per_file", 16)),
        )
        values.update({k: v for k, v in overrides.items() if v is not None and k != "generator"})
        return cls(dataset=Path(dataset), **values)


@dataclass(frozen=True)
class PoolPlan:
    """What every log task needs; picklable (loky, Ray)."""

    generator: Generator
    grid: SchemeGrid
    seed: int
    metrics: str  # pdms | epdms | both
    computed: tuple[str, ...]
    label_metric: str
    rule: KOptRule
    human_filter: bool
    scenes_per_file: int
    fingerprint: dict


@dataclass(frozen=True)
class PoolsSummary:
    jobs: JobSummary
    scenes: int  # scenes pooled by this run
    candidates: int
    failed_scenes: int  # failures rows written by this run
    seconds: float

    @property
    def max_rss_mb(self) -> float:
        """Largest resident set of any process that pooled a log in this run (NaN if none did)."""
        return max((r.extra.get("max_rss_mb", float("nan")) for r in self.jobs.results if r.status == "done"), default=float("nan"))

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    def render(self) -> str:
        rate = self.scenes / self.seconds if self.seconds > 0 else float("nan")
        lines = [self.jobs.render(list(TABLES) + ["failures"]),
                 f"pools: {self.scenes} scenes, {self.candidates} candidates in {self.seconds:.1f} s "
                 f"({rate:.2f} scenes/s); {self.failed_scenes} scenes failed (table failures, stage {STAGE}), "
                 f"{len(self.jobs.failed)} logs failed; peak worker RSS {self.max_rss_mb:.0f} MB"]
        return "\n".join(lines)


# -- scene selection ------------------------------------------------------------------------
def select_scenes(dataset: Dataset, where: str | None) -> dict[str, tuple[str, tuple[str, ...]]]:
    """log → (split, sorted scene tokens) of the scenes matching the SQL ``where`` clause."""
    import duckdb

    from clear_data.tables.sql import connect

    if not dataset.has_table("scenes"):
        raise NoDataError(f"{dataset.root}: no scenes table; run `clear-data ingest` first")
    sql = "SELECT log_name, split, scene_token FROM scenes" + (f" WHERE ({where})" if where else "")
    try:
        rows = connect(dataset).execute(sql + " ORDER BY log_name, scene_token").fetchall()
    except duckdb.Error as exc:
        raise ConfigError(f"--scenes {where!r} is not a valid WHERE clause over the scenes table: {exc}") from exc
    out: dict[str, tuple[str, list[str]]] = {}
    for log, split, token in rows:
        out.setdefault(log, (split, []))[1].append(token)
    return {log: (split, tuple(tokens)) for log, (split, tokens) in out.items()}


def _tokens_digest(tokens: tuple[str, ...]) -> str:
    return hashlib.sha256("\n".join(tokens).encode()).hexdigest()


# -- one log ---------------------------------------------------------------------------------
def _remove_parts(dataset: Dataset, split: str, log: str) -> None:
    """Drop part files of an unfinished earlier attempt at this log (they may be more than this run writes)."""
    for table in TABLES:
        folder = dataset.shard_path(table, log, {"split": split}).parent
        if folder.is_dir():
            for path in folder.iterdir():
                name = path.name
                if (name.startswith(log + PART) and name.endswith(".parquet")) or \
                        (name.startswith(f".{log}{PART}") and name.endswith(".tmp")):  # a write cut short by a kill
                    path.unlink()


def _read_caches(dataset: Dataset, metric: MetricVersion, split: str, log: str):
    """The log's metric-cache table (arrow) and token → row, or a named error if the stage has not run."""
    if dataset.done_record(metric.cache_table, log) is None:
        raise NoDataError(f"log {log}: {metric.cache_table} not complete; run "
                          f"`clear-data metric-cache --version {metric.name}` first")
    path = dataset.shard_path(metric.cache_table, log, {"split": split})
    if not path.is_file():  # every scene of the log failed caching
        return None, {}
    table = dataset.read_shard(metric.cache_table, log, {"split": split})
    return table, {t: i for i, t in enumerate(table.column("scene_token").to_pylist())}


def _exit_hook() -> None:
    global _parts_written
    limit = os.environ.get(EXIT_HOOK)
    _parts_written += 1
    if limit and _parts_written >= int(limit):
        os._exit(75)  # as abrupt as a kill: no cleanup, no done marker


def pool_log(shard: str, dataset: Dataset, split: str, tokens: tuple[str, ...], plan: PoolPlan) -> ShardResult:
    """Pools of one log's selected scenes, written part by part, then its done marker."""
    cpu_start = time.process_time()
    metrics = pool_versions(plan.metrics)
    positives = load_positives(dataset, split, shard)
    caches = {m.name: _read_caches(dataset, m, split, shard) for m in metrics}
    _remove_parts(dataset, split, shard)
    files, failures, pooled = [], [], 0
    for part, start in enumerate(range(0, len(tokens), plan.scenes_per_file)):
        chunk = tokens[start:start + plan.scenes_per_file]
        records = {}
        for m in metrics:
            table, index = caches[m.name]
            rows = [index[t] for t in chunk if t in index]
            records[m.name] = {c.scene_token: c for c in caches_from_table(table.take(rows))} if rows else {}
        pools = []
        for token in chunk:
            try:
                pools.append(_pool_scene(token, positives, records, metrics, plan))
            except ClearDataError as exc:
                failures.append(SceneFailure(token, exc))
        if pools:
            name = f"{shard}{PART}{part:05d}"
            tables = {"candidates": candidates_table(pools, shard, plan.grid, plan.generator.name, plan.computed),
                      "schemes": schemes_table(pools, shard, plan.grid, plan.computed),
                      "labels": labels_table(pools, shard, plan.grid, plan.computed, plan.label_metric, plan.rule)}
            files += [dataset.write_shard(t, tables[t], name, {"split": split}) for t in TABLES]
            pooled += len(pools)
            _exit_hook()
    files.append(dataset.write_shard("failures", failures_table(shard, failures), shard, {"stage": STAGE}))
    dataset.mark_done(STAGE, shard, files, {"config": plan.fingerprint, "scenes_sha256": _tokens_digest(tokens),
                                           "scenes": pooled, "failed": len(failures)})
    rows = {"candidates": pooled * plan.grid.total_candidates, "schemes": pooled * plan.grid.num_schemes, "labels": pooled,
            "failures": len(failures)}
    return ShardResult(shard, "done", rows=rows, extra={"max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                                                        "cpu_s": time.process_time() - cpu_start})


def _pool_scene(token: str, positives: dict, records: dict, metrics: tuple[MetricVersion, ...], plan: PoolPlan):
    caches = {}
    for m in metrics:
        if token not in records[m.name]:
            raise SceneError(token, f"no {m.cache_table} row (see failures, stage {m.cache_table})")
        caches[m.name] = records[m.name][token]
    if token not in positives:
        raise SceneError(token, "no positive set (see failures, stage positives)")
    p = positives[token]
    scene = GeneratorScene(token, p.expert, p.poses)
    return build_pool(scene, plan.generator, plan.grid, plan.seed, metrics, caches, plan.rule, plan.human_filter)


def _dispatch(shard, root, selection, plan):
    split, tokens = selection[shard]
    return pool_log(shard, Dataset(root), split, tokens, plan)


# -- the job ---------------------------------------------------------------------------------
def load_resources(dataset: Dataset, needs: tuple[str, ...]) -> dict[str, Any]:
    loaders = {"pca_basis": _load_basis}
    unknown = [n for n in needs if n not in loaders]
    if unknown:
        raise ConfigError(f"no loader for generator resources {unknown}")
    return {n: loaders[n](dataset) for n in needs}


def _load_basis(dataset: Dataset):
    from pipelines.pca import load_basis

    if not dataset.has_table("pca_basis"):
        raise NoDataError(f"{dataset.root}: no pca_basis table; run `clear-data pca` first")
    return load_basis(dataset)


def make_plan(config: PoolsConfig, dataset: Dataset) -> PoolPlan:
    spec = generator_spec(config.generator)
    generator = build_generator(config.generator, load_resources(dataset, spec.needs), config.generator_params)
    fingerprint = {
        "generator": generator.describe(),
        "grid": {"alphas": list(config.grid.alphas), "sizes": list(config.grid.sizes)},
        "seed": config.seed, "metrics": list(config.computed), "label_metric": config.labelled_by,
        "k_opt": rule_label(config.rule), "human_filter": config.human_filter, "scenes_per_file": config.scenes_per_file,
        "schemas": {t: load_schema(t).version for t in TABLES},
    }
    fingerprint = json.loads(json.dumps(fingerprint))  # the form a done record holds
    return PoolPlan(generator, config.grid, config.seed, config.metrics, config.computed, config.labelled_by, config.rule,
                    config.human_filter, config.scenes_per_file, fingerprint)


def _complete(dataset: Dataset, shard: str, tokens: tuple[str, ...], fingerprint: dict) -> bool:
    record = dataset.done_record(STAGE, shard)
    return record is not None and record.get("config") == fingerprint and record.get("scenes_sha256") == _tokens_digest(tokens)


def run(config: PoolsConfig) -> PoolsSummary:
    dataset = Dataset(config.dataset)
    plan = make_plan(config, dataset)
    selection = select_scenes(dataset, config.scenes)
    if not selection:
        raise NoDataError(f"{dataset.root}: no scenes match --scenes {config.scenes!r}")
    shards = sorted(selection)
    jobs = run_shards(STAGE, _dispatch, shards, dataset.root, selection, plan, workers=config.workers, unit="scene",
                      progress=config.progress, weights={s: len(selection[s][1]) for s in shards}, backend=config.backend,
                      complete=lambda s: _complete(dataset, s, selection[s][1], plan.fingerprint))
    dataset.update_manifest(STAGE, {"config": plan.fingerprint, "scenes": config.scenes,
                                    "failed": {r.shard: r.error for r in jobs.failed}})
    done = [r for r in jobs.results if r.status == "done"]
    summary = PoolsSummary(jobs, sum(r.rows.get("labels", 0) for r in done), sum(r.rows.get("candidates", 0) for r in done),
                           sum(r.rows.get("failures", 0) for r in done), jobs.seconds)
    if config.figures_dir is not None:
        draw_figures(dataset, Path(config.figures_dir), config.figure_scenes)
    return summary



# -- pictures --------------------------------------------------------------------------------
def draw_figures(dataset: Dataset, out: Path, scenes: int = 4) -> list[Path]:
    """BEV PNGs of the first ``scenes`` pooled scenes (by token) and ``pools_summary.png``."""
    import pyarrow.dataset as pds

    from clear_data.pools.figures import BevScene, SchemeSummary, draw_bev, draw_summary
    from clear_data.tables.codecs import list_array_to_numpy
    from clear_data.tables.sql import connect

    con = connect(dataset)
    metric = con.execute("SELECT label_metric FROM labels LIMIT 1").fetchall()[0][0]
    cells = con.execute(f"""SELECT n, alpha, avg({metric}_mean), avg({metric}_max), avg(diversity_m), avg(expert_distance_m),
                        count(DISTINCT scene_token) FROM schemes GROUP BY n, alpha ORDER BY n, alpha""").fetchnumpy()
    columns = list(cells.values())
    paths = [draw_summary(SchemeSummary(np.asarray(columns[0]), *(np.asarray(c, dtype=np.float64) for c in columns[1:6]),
                                        metric=metric, scenes=int(np.max(columns[6]))), Path(out) / "pools_summary.png")]
    chosen = con.execute("""SELECT l.scene_token, l.log_name, l.split, s.future_poses FROM labels l
                            JOIN scenes s USING (scene_token) ORDER BY l.scene_token LIMIT ?""", [scenes]).fetchall()
    for token, log, split, future in chosen:
        cand = dataset.read("candidates", columns=["poses", "alpha"], filter=pds.field("scene_token") == token)
        cache = _figure_cache(dataset, split, log, token)
        obs = cache.observation
        here = obs.present[0]
        agents = np.stack([obs.x[0, here], obs.y[0, here], obs.heading[0, here], obs.length[here], obs.width[here]], axis=-1)
        scene = BevScene(token, cache.ego.rear_axle, cache.drivable.polygons, agents, np.asarray(future, dtype=np.float64),
                         list_array_to_numpy(cand.column("poses"), (8, 3), "candidates.poses"),
                         cand.column("alpha").to_numpy())
        paths.append(draw_bev(scene, Path(out) / f"bev_{token}.png"))
    return paths


def _figure_cache(dataset: Dataset, split: str, log: str, token: str):
    """The scene's v1 metric cache (map and agents), or the v2 one's core when only v2 exists."""
    import pyarrow.compute as pc

    for table in ("metric_cache_v1", "metric_cache_v2"):
        if dataset.shard_path(table, log, {"split": split}).is_file():
            rows = dataset.read_shard(table, log, {"split": split})
            rows = rows.filter(pc.equal(rows.column("scene_token"), token))
            if rows.num_rows:
                return caches_from_table(rows)[0]
    raise NoDataError(f"scene {token}: no metric cache row to draw its map from")
