"""Score-vocabulary job: every scene × every vocabulary entry, in a label setting → table
``vocabulary_scores`` (one shard per log and setting).

The setting (metric, progress mode, human filter, EC option, K) names the partition, so the
labels GTRS/ZTRS want (``--metric epdms --progress-mode gen_gt --rule ztrs``) and those WoTE wants
(``--metric pdms --progress-mode pool --rule wote``) live side by side. A 10 Hz vocabulary is
scored from its own 40 poses, a goal-point vocabulary gets its goal-DAC labels only. A shard's inputs are its log's ingest shard, its
metric cache, the vocabulary (by content), the setting and the schema: a changed input redoes it,
a re-imported vocabulary retracts it. The scoring itself is ``clear_data.labels``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import BACKENDS, JobSummary, plan_inputs, run_shards
from clear_data.labels.score import CHUNK
from clear_data.labels.settings import LabelSettings
from clear_data.labels.shard import LabelPlan, label_log
from clear_data.labels.table import STAGE, TABLE, shard_name
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.tables import Dataset, digest_json, load_schema
from clear_data.trajectory.tables import VOCABULARY, choose_vocabulary_size, vocabulary_shard


@dataclass(frozen=True)
class ScoreVocabularyConfig:
    dataset: Path
    metric: str = "epdms"
    progress_mode: str = "official"
    vocabulary_size: int | None = None  # K; None = the largest vocabulary present
    human_filter: bool = True
    ec: str = "none"
    rule: str = "navsim"  # navsim | ztrs | wote (clear_data.labels.rules)
    workers: int = 1
    backend: str = "loky"
    scenes_per_file: int = 64
    chunk: int = CHUNK  # entries per scoring call (memory only: results do not depend on it)
    logs: frozenset[str] | None = None  # only these logs (None = all)
    progress: bool = True

    def __post_init__(self) -> None:
        self.settings  # named errors for a bad metric, mode, EC option or filter choice
        if self.backend not in BACKENDS:
            raise ConfigError(f"--backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.workers < 1 or self.scenes_per_file < 1 or self.chunk < 1:
            raise ConfigError(f"--workers, scenes per file and chunk must be >= 1, got {self.workers}, "
                              f"{self.scenes_per_file}, {self.chunk}")

    @property
    def settings(self) -> LabelSettings:
        return LabelSettings(self.metric, self.progress_mode, self.human_filter, self.ec, self.rule)


@dataclass(frozen=True)
class ScoreVocabularySummary:
    jobs: JobSummary
    setting: str
    vocabulary_size: int
    scenes: int  # scored in this run
    failed_scenes: int
    cpu_s: float  # CPU seconds of the shards computed in this run

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    @property
    def max_rss_mb(self) -> float | None:
        return max((r.extra["max_rss_mb"] for r in self.jobs.done), default=None)

    def render(self) -> str:
        lines = [self.jobs.render([TABLE, "failures"])]
        if self.scenes:
            wall = max(self.jobs.seconds, 1e-9)
            rss = f", peak worker RSS {self.max_rss_mb:.0f} MB" if self.max_rss_mb is not None else ""
            lines.append(f"score-vocabulary {self.setting}: {self.scenes} scenes × {self.vocabulary_size} entries in "
                         f"{self.jobs.seconds:.1f} s ({self.scenes / wall:.2f} scenes/s, {self.cpu_s / self.scenes:.2f} CPU s "
                         f"per scene{rss})")
        if self.failed_scenes:
            lines.append(f"  {self.failed_scenes} scenes failed (table failures, stage {STAGE.name})")
        return "\n".join(lines)


def _require_cache(dataset: Dataset, settings: LabelSettings) -> None:
    version = settings.version
    if not dataset.markers(version.cache_table):
        raise NoDataError(f"{dataset.root}: {settings.metric} labels need table {version.cache_table}; "
                          f"run `clear-data metric-cache --metric {settings.metric}` first")


def _dispatch(shard, root, logs, plan, inputs, progress):
    log, split = logs[shard]
    return label_log(shard, Dataset(root), log, split, plan, inputs[shard], progress)


def run(config: ScoreVocabularyConfig) -> ScoreVocabularySummary:
    dataset = Dataset(config.dataset)
    settings = config.settings
    size = choose_vocabulary_size(dataset, config.vocabulary_size)
    _require_cache(dataset, settings)
    ingested = log_shards(dataset)
    if not ingested:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    vocabulary = dataset.upstream(VOCABULARY.name, vocabulary_shard(size), VOCABULARY.command)
    plan = LabelPlan(settings, size, next(iter(vocabulary.values())), config.scenes_per_file, config.chunk)
    logs = {shard_name(log, plan.setting): (log, split) for log, (split, _) in sorted(ingested.items())
            if config.logs is None or log in config.logs}
    version = settings.version
    settings_digest = digest_json({**settings.describe(), "vocabulary_size": size, "scenes_per_file": config.scenes_per_file,
                                   "schema": load_schema(TABLE).version})
    inputs, blocked = plan_inputs(list(logs), lambda s: {
        **dataset.upstream(INGEST.name, logs[s][0], INGEST.command),
        **dataset.upstream(version.cache_table, logs[s][0], version.cache_stage.command),
        **vocabulary, "config": settings_digest, "code": __version__})
    weights = {s: dataset.marker(INGEST.name, logs[s][0]).extra.get("scenes", 1) for s in logs}
    jobs = run_shards(STAGE.name, _dispatch, list(logs), dataset.root, logs, plan, inputs, workers=config.workers,
                      backend=config.backend, unit="scene", weights=weights, progress=config.progress, blocked=blocked,
                      complete=lambda s: dataset.is_current(STAGE.name, s, inputs[s]))
    dataset.update_manifest(f"{STAGE.name}_{plan.setting}", {**settings.describe(), "vocabulary_size": size,
                                                             "failed": {r.shard: r.error for r in jobs.failed}})
    return ScoreVocabularySummary(jobs, plan.setting, size, int(jobs.total("scenes")), int(jobs.total("failed")),
                                  float(jobs.total("cpu_s")))
