"""Export job: a dataset's vocabulary labels (or pools) in the files GTRS / WoTE / GoalFlow load.

The plan: pick the source (one ``vocabulary_scores`` setting — the only one of the format's
metric, preferring the consumer's own EP mode — or the ``candidates`` of the pools), check the
vocabulary it was scored on is still the dataset's, stream the rows into the format's files
(``clear_data.labels.exports``) and report what consumers need to know: tokens, K, scenes of the
dataset without labels (their loaders have no fallback for a missing token), convention notes.
Files appear only when complete (temporary names, renamed at the end); a rerun rewrites the
same bytes. SIGINT / SIGTERM discard the unfinished files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow.dataset as ds
from tqdm.auto import tqdm

from clear_data.errors import ConfigError, NoDataError
from clear_data.jobs import stop_signals
from clear_data.labels.exports import FORMATS, ExportResult, VocabularyFiles, check_export, export_labels
from clear_data.labels.sources import LabelSource, pools_source, vocabulary_source
from clear_data.tables import Dataset
from clear_data.trajectory.tables import VOCABULARY, read_source_poses, read_vocabulary, vocabulary_shard

SOURCES = ("vocabulary", "pools")


@dataclass(frozen=True)
class ExportConfig:
    dataset: Path
    format: str  # gtrs | wote | goalflow
    out: Path
    source: str = "vocabulary"  # vocabulary | pools
    shards: int = 1  # gtrs / wote: N files of contiguous tokens (merged by dict union)
    setting: str | None = None  # a vocabulary_scores setting (default: the only one that fits the format)
    metric: str | None = None  # default: the format's (gtrs epdms, wote pdms); goalflow: pdms, else epdms
    split: str | None = None  # only this split's scenes
    generator: str | None = None  # pools: the generator whose pools (needed when several are present)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ConfigError(f"--format must be one of {tuple(FORMATS)}, got {self.format!r}")
        if self.source not in SOURCES:
            raise ConfigError(f"--source must be one of {SOURCES}, got {self.source!r}")
        if self.setting is not None and self.source != "vocabulary":
            raise ConfigError("--setting names a vocabulary_scores setting; it needs --source vocabulary")
        if self.generator is not None and self.source != "pools":
            raise ConfigError("--generator picks pools; it needs --source pools")


@dataclass(frozen=True)
class ExportSummary:
    result: ExportResult
    source: LabelSource
    unlabelled: int  # scenes of the dataset (split) with no labels in the source

    @property
    def exit_code(self) -> int:
        return 0

    def render(self) -> str:
        r = self.result
        where = self.source.describe.get("setting") or f"generator {self.source.describe.get('generator') or '-'}"
        lines = [f"export {r.format}: {r.tokens} tokens × K={r.size} from {self.source.kind} ({where}, {self.source.metric}, "
                 f"EP {self.source.progress_mode}) → {r.out}",
                 f"  files: {', '.join(r.files)}" + (f" and {r.tokens} dac_label/{{token}}.gz.npz" if r.format == "goalflow"
                                                     else "")]
        lines += [f"  note: {n}" for n in r.notes]
        if self.unlabelled:
            lines.append(f"  {self.unlabelled} scenes of the dataset have no labels (failed or not scored; see table failures): "
                         "a loader that meets their tokens raises KeyError")
        return "\n".join(lines)


def _source(config: ExportConfig, dataset: Dataset) -> tuple[LabelSource, VocabularyFiles | None]:
    fmt = FORMATS[config.format]
    if config.source == "pools":
        metric = config.metric or fmt.metric
        if metric is None:  # goalflow takes either DAC
            metric = "pdms" if _pools_have(dataset, "pdms") else "epdms"
        return pools_source(dataset, metric, config.split, config.generator), None
    source = vocabulary_source(dataset, config.setting, config.metric or fmt.metric, fmt.prefer, config.split, fmt.prefer_hz)
    k = source.vocabulary_size
    marker = dataset.marker(VOCABULARY.name, vocabulary_shard(k))
    if marker is None or marker.digest != source.describe["vocabulary"]:
        raise NoDataError(f"{dataset.root}: setting {source.describe['setting']} was scored on another size-{k} vocabulary "
                          f"than the one present; rerun `clear-data score-vocabulary`")
    source_poses, hz = read_source_poses(dataset, k)
    return source, VocabularyFiles(read_vocabulary(dataset, k).poses, source_poses, hz)


def _pools_have(dataset: Dataset, metric: str) -> bool:
    files = dataset.files("candidates")
    if not files:
        return False
    import pyarrow.parquet as pq

    column = pq.read_table(files[0], columns=[metric]).column(metric)
    return column.null_count < len(column)


def _unlabelled(dataset: Dataset, split: str | None, labelled: int) -> int:
    scenes = dataset.read("scenes", columns=["scene_token"], filter=None if split is None else ds.field("split") == split)
    return max(0, scenes.num_rows - labelled)


def run(config: ExportConfig) -> ExportSummary:
    dataset = Dataset(config.dataset)
    source, vocabulary = _source(config, dataset)
    check_export(config.format, source, vocabulary, config.shards)
    bar = tqdm(total=source.scene_count(), desc=f"export {config.format}", unit="scene", disable=not config.progress,
               dynamic_ncols=True)
    try:
        with stop_signals():
            result = export_labels(config.format, source, Path(config.out), vocabulary, config.shards, bar.update)
    finally:
        bar.close()
    return ExportSummary(result, source, _unlabelled(dataset, config.split, result.tokens))
