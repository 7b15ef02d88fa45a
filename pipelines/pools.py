"""Pools job: per scene, candidates of every scheme k = (α, N), scored with PDMS / EPDMS, with scheme
statistics and k_opt → tables ``candidates``, ``schemes``, ``labels`` (one shard per log).

The plan: read the configuration (``pipelines/configs/pools.toml``, the one home of its
defaults), build the generator, select scenes, compute each log's inputs (ingest, metric caches,
the generator's own upstream shards, the configuration and the scene selection), run the logs
that are not current (``clear_data.pools.shard``), summarise, draw. Everything else is library.
"""

from __future__ import annotations

import importlib
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import BACKENDS, JobSummary, plan_inputs, run_shards
from clear_data.navsim.stage import INGEST
from clear_data.pools import drift_pca
from clear_data.pools.generator import GeneratorSpec
from clear_data.pools.labels import KOptRule
from clear_data.pools.metrics import pool_versions
from clear_data.pools.report import compare_generators, draw_figures, render_k_opt
from clear_data.pools.schemes import SchemeGrid
from clear_data.pools.shard import TABLES, PoolPlan, pool_log, pools_stage
from clear_data.pools.tables import rule_label
from clear_data.splits import read_splits
from clear_data.tables import Dataset, digest_json, load_schema
from clear_data.tables.sql import select_scenes

# the job's registry, explicit: name → spec, or "module:attribute" of one imported when asked for (torch stays out of
# the data-only generators' runs)
GENERATORS: dict[str, GeneratorSpec | str] = {
    drift_pca.SPEC.name: drift_pca.SPEC,
    "constant-velocity": "clear_data.pools.baselines:CONSTANT_VELOCITY",
    "vocabulary": "clear_data.pools.baselines:COMMAND_VOCABULARY",
    "clear-decoder": "clear_models.decoder.generator:SPEC",
}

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
    """Build with :meth:`from_toml`: the job's defaults live in ``pipelines/configs/pools.toml`` only."""

    dataset: Path
    generator: str
    generator_params: dict[str, Any]
    grid: SchemeGrid
    metric: str  # pdms | epdms | both
    label_metric: str  # "" = the first computed (pdms when computed)
    rule: KOptRule
    seed: int
    human_filter: bool
    scenes_per_file: int
    scenes: str | None = None  # SQL WHERE clause over the scenes table (duckdb)
    roles: tuple[str, ...] = ()  # only the logs of these roles (clear_data.splits); () = every log
    workers: int = 1
    backend: str = "loky"  # loky | ray
    progress: bool = True
    figures_dir: Path | None = None  # write the summary PNGs and BEV PNGs here
    figure_scenes: int = 4

    def __post_init__(self) -> None:
        pool_versions(self.metric)  # a named error for an unknown choice
        if self.label_metric and self.label_metric not in self.computed:
            raise ConfigError(f"label_metric {self.label_metric!r} is not computed with --metric {self.metric}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"--backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.scenes_per_file < 1 or self.workers < 1:
            raise ConfigError(f"scenes_per_file and --workers must be >= 1, got {self.scenes_per_file}, {self.workers}")

    @property
    def computed(self) -> tuple[str, ...]:
        return tuple(v.name for v in pool_versions(self.metric))

    @property
    def labelled_by(self) -> str:
        return self.label_metric or self.computed[0]

    @classmethod
    def from_toml(cls, dataset: Path, path: Path | None = None, **overrides) -> "PoolsConfig":
        """The defaults file, then ``path`` (a TOML of the same layout, any subset of keys), then the
        ``overrides`` that are not None (CLI flags)."""
        raw = tomllib.loads(resources.files("pipelines").joinpath("configs/pools.toml").read_text())
        if path is not None:
            try:
                user = tomllib.loads(Path(path).read_text())
            except (OSError, tomllib.TOMLDecodeError) as exc:
                raise ConfigError(f"{path}: cannot read the pools configuration ({exc})") from None
            raw = _merge(raw, user)
        generator = overrides.pop("generator", None) or raw["generator"]
        params = dict(raw.get("generators", {}).get(generator, {}))
        checkpoint = overrides.pop("checkpoint", None)
        if checkpoint is not None:  # --checkpoint DIR: the learned generator's run
            params["checkpoint"] = str(Path(checkpoint).resolve())
        device = overrides.pop("device", None)
        if device is not None:  # --device: where a learned generator runs (not part of what its pools are)
            params["device"] = device
        values = dict(generator=generator, generator_params=params, roles=tuple(raw.get("roles", ())),
                      grid=SchemeGrid(**raw.get("grid", {})), metric=raw["metric"], label_metric=raw["label_metric"],
                      rule=KOptRule(**raw.get("k_opt", {})), seed=int(raw["seed"]), human_filter=bool(raw["human_filter"]),
                      scenes_per_file=int(raw["scenes_per_file"]))
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(dataset=Path(dataset), **values)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        out[key] = _merge(base[key], value) if isinstance(value, dict) and isinstance(base.get(key), dict) else value
    return out


@dataclass(frozen=True)
class PoolsSummary:
    jobs: JobSummary
    scenes: int  # scenes pooled by this run
    candidates: int
    failed_scenes: int  # failures rows written by this run
    k_opt: str  # the k_opt histogram of the whole labels table
    figures: list[Path] = field(default_factory=list)
    skipped_trained_logs: int = 0  # logs left out because the generator trained on them

    @property
    def max_rss_mb(self) -> float | None:
        """Largest resident set of any process that pooled a log in this run (None if none did)."""
        return max((r.extra["max_rss_mb"] for r in self.jobs.done), default=None)

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    def render(self) -> str:
        lines = [self.jobs.render(list(TABLES) + ["failures"])]
        if self.scenes:
            rss = f"; peak worker RSS {self.max_rss_mb:.0f} MB" if self.max_rss_mb is not None else ""
            lines.append(f"pools: {self.scenes} scenes, {self.candidates} candidates in {self.jobs.seconds:.1f} s "
                         f"({self.scenes / max(self.jobs.seconds, 1e-9):.2f} scenes/s){rss}")
        if self.failed_scenes:
            lines.append(f"  {self.failed_scenes} scenes failed (table failures, stage {self.jobs.stage})")
        if self.skipped_trained_logs:
            lines.append(f"  {self.skipped_trained_logs} logs left out: the generator trained on them (in-sample pools)")
        if self.k_opt:
            lines.append("  " + self.k_opt)
        if self.figures:
            lines.append(f"  figures: {self.figures[0].parent}/ ({len(self.figures)} PNGs)")
        return "\n".join(lines)


def make_plan(config: PoolsConfig, dataset: Dataset, generators: Mapping[str, GeneratorSpec | str]) -> PoolPlan:
    if config.generator not in generators:
        raise ConfigError(f"unknown generator {config.generator!r}; registered: {sorted(generators)}")
    spec = generators[config.generator]
    if isinstance(spec, str):
        module, attribute = spec.split(":")
        spec = getattr(importlib.import_module(module), attribute)
    return PoolPlan(spec, spec.build(dataset, config.generator_params), config.grid, config.seed,
                    pool_versions(config.metric), config.labelled_by, config.rule, config.human_filter, config.scenes_per_file)


def log_inputs(dataset: Dataset, plan: PoolPlan, log: str, tokens: tuple[str, ...], settings: str) -> dict[str, str]:
    """What a log's pools are built from: scenes, metric caches, the generator's inputs, config, selection."""
    inputs = dataset.upstream(INGEST.name, log, INGEST.command)
    for version in plan.metrics:
        inputs.update(dataset.upstream(version.cache_table, log, version.cache_stage.command))
    inputs.update(plan.spec.upstream(dataset, log, plan.generator))
    return {**inputs, "config": settings, "scenes": digest_json(list(tokens)), "code": __version__}


def _dispatch(shard, root, selection, plan, inputs, progress):
    split, tokens = selection[shard]
    return pool_log(shard, Dataset(root), split, tokens, plan, inputs[shard], progress)


def select_logs(dataset: Dataset, config: PoolsConfig, generator) -> tuple[dict, list[str]]:
    """log → (split, tokens) to pool: ``--scenes``, then ``--roles``, never a log the generator trained on.
    Also the logs left out for that last reason."""
    selection = select_scenes(dataset, config.scenes)
    if config.roles:
        keep = set(read_splits(dataset).logs(*config.roles))
        selection = {log: v for log, v in selection.items() if log in keep}
    trained = sorted(set(selection) & set(getattr(generator, "trained_logs", ())))
    selection = {log: v for log, v in selection.items() if log not in trained}
    if not selection:
        raise NoDataError(f"{dataset.root}: no scenes to pool (--scenes {config.scenes!r}, --roles {list(config.roles)}"
                          + (f"; {len(trained)} logs left out: the generator trained on them" if trained else "") + ")")
    return selection, trained


def run(config: PoolsConfig, generators: Mapping[str, GeneratorSpec | str] = GENERATORS) -> PoolsSummary:
    dataset = Dataset(config.dataset)
    plan = make_plan(config, dataset, generators)
    selection, trained = select_logs(dataset, config, plan.generator)
    shards = sorted(selection)
    settings = digest_json({"generator": plan.generator.describe(), "grid": [list(plan.grid.alphas), list(plan.grid.sizes)],
                            "seed": plan.seed, "metrics": list(plan.computed), "label_metric": plan.label_metric,
                            "k_opt": rule_label(plan.rule), "human_filter": plan.human_filter,
                            "scenes_per_file": plan.scenes_per_file, "schemas": {t: load_schema(t).version for t in TABLES}})
    inputs, blocked = plan_inputs(shards, lambda s: log_inputs(dataset, plan, s, selection[s][1], settings))
    stage = pools_stage(plan.spec.name)
    jobs = run_shards(stage.name, _dispatch, shards, dataset.root, selection, plan, inputs, workers=config.workers,
                      backend=config.backend, unit="scene", weights={s: len(selection[s][1]) for s in shards},
                      progress=config.progress, blocked=blocked, complete=lambda s: dataset.is_current(stage.name, s, inputs[s]))
    dataset.update_manifest(stage.name, {"generator": plan.generator.describe(), "metrics": list(plan.computed),
                                         "scenes": config.scenes, "failed": {r.shard: r.error for r in jobs.failed}})
    generator = plan.spec.name
    pooled = any(f.table == "labels" for m in dataset.markers(stage.name) for f in m.files)
    figures = (draw_figures(dataset, Path(config.figures_dir), generator, config.figure_scenes)
               if config.figures_dir and pooled else [])
    present = sorted(set(dataset.read("labels", columns=["generator"]).column("generator").to_pylist())) if figures else []
    if len(present) > 1:  # pools of several generators: side by side over their common scenes
        figures.append(compare_generators(dataset, present, Path(config.figures_dir)))
    return PoolsSummary(jobs, int(jobs.total("scenes")), int(jobs.rows("candidates")), int(jobs.total("failed")),
                        render_k_opt(dataset, generator) if pooled else "", figures, len(trained))

