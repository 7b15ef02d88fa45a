"""Where an export's labels come from: a ``vocabulary_scores`` setting, or the pools (``candidates``).

Either way the export sees one :class:`SceneLabels`-like record per scene, streamed part file by
part file (one file's rows in memory at a time), with the sub-scores under this toolkit's names.
A vocabulary has one set of poses for every scene (the ``vocabulary`` table); a pool's K
candidates are the scene's own, so pool records carry their poses.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from clear_data.errors import ConfigError, NoDataError, SchemaError
from clear_data.labels.table import SCORE_COLUMNS, TABLE, read_rows
from clear_data.pdm.versions import metric_version
from clear_data.tables import Dataset, load_schema
from clear_data.tables.codecs import list_array_to_numpy
from clear_data.tables.dataset import read_validated

POOLS_TABLE = "candidates"


@dataclass(frozen=True)
class SceneLabelSet:
    """One scene's labels: (K,) arrays by name (nc, dac, …, score, progress_m[, goal_dac]); pools: its poses."""

    scene_token: str
    values: dict[str, np.ndarray]
    poses: np.ndarray | None = None  # (K, 8, 3) for a pool; None: the vocabulary's entries


@dataclass(frozen=True)
class LabelSource:
    kind: str  # vocabulary | pools
    metric: str
    progress_mode: str
    files: tuple[tuple[Path, str], ...]  # (part file, split), in path order
    describe: dict = field(default_factory=dict)  # recorded in the export's export_{format}.json
    vocabulary_size: int | None = None  # K of a vocabulary source
    rule: str = "navsim"  # the label rule of a vocabulary source (clear_data.labels.rules); pools: navsim
    scored_hz: int = 2  # the entries' pose rate as scored (0: goal points)

    @property
    def rows(self) -> int:
        """Scenes (vocabulary) or candidates (pools), from the file footers."""
        return sum(pq.ParquetFile(path).metadata.num_rows for path, _ in self.files)

    def scene_count(self) -> int:
        """Scenes the source holds (a pool file's rows are candidates: its distinct tokens are counted)."""
        if self.kind == "vocabulary":
            return self.rows
        return sum(len(pc.unique(pq.read_table(path, columns=["scene_token"]).column("scene_token"))) for path, _ in self.files)

    def scenes(self) -> Iterator[SceneLabelSet]:
        reader = _vocabulary_scenes if self.kind == "vocabulary" else _pool_scenes
        for path, split in self.files:
            yield from reader(path, split, self.metric)


def _partition(path: Path, key: str, default: str | None = None) -> str | None:
    for part in path.parts:
        if part.startswith(f"{key}="):
            return part[len(key) + 1:]
    if default is not None:
        return default
    raise SchemaError(f"{path}: no {key}= partition in the path")


def settings_present(dataset: Dataset) -> list[str]:
    """The ``setting`` partitions of ``vocabulary_scores`` with committed files, sorted."""
    return sorted({_partition(p, "setting") for p in dataset.files(TABLE)})


def vocabulary_source(dataset: Dataset, setting: str | None = None, metric: str | None = None, prefer: tuple[str, ...] = (),
                      split: str | None = None, prefer_hz: int | None = None) -> LabelSource:
    """One ``vocabulary_scores`` setting: ``setting`` if given, else the only one of ``metric`` left after keeping,
    preference by preference, those naming ``prefer`` parts (``gen_gt``, ``ec_none``) when any do, then those scored
    at ``prefer_hz`` (0: goal points) when any are; a named error listing the settings otherwise."""
    present = settings_present(dataset)
    if not present:
        raise NoDataError(f"{dataset.root}: no vocabulary_scores; run `clear-data score-vocabulary` first")
    if setting is not None:
        if setting not in present:
            raise ConfigError(f"--setting {setting!r}: not in {dataset.root}; have {present}")
        chosen = [setting]
    else:
        chosen = [s for s in present if metric is None or s.split("-")[0] == metric_version(metric).name]
        for part in prefer:
            chosen = [s for s in chosen if part in s.split("-")] or chosen
        if prefer_hz is not None and len(chosen) > 1:
            chosen = [s for s in chosen if _scored_hz(dataset, s) == prefer_hz] or chosen
        if len(chosen) != 1:
            need = f" with metric {metric}" if metric else ""
            raise ConfigError(f"{dataset.root}: {len(chosen)} vocabulary_scores settings{need} ({chosen or present}); "
                              "choose one with --setting")
    files = tuple((p, _partition(p, "split")) for p in dataset.checked_files(TABLE)
                  if _partition(p, "setting") == chosen[0] and (split is None or _partition(p, "split") == split))
    if not files:
        raise NoDataError(f"{dataset.root}: setting {chosen[0]} has no rows{f' in split {split}' if split else ''}")
    head = pq.read_table(files[0][0], columns=["metric", "progress_mode", "vocabulary_size", "vocabulary", "rule",
                                               "scored_hz"]).slice(0, 1).to_pylist()[0]
    return LabelSource("vocabulary", head["metric"], head["progress_mode"], files,
                       {"source": "vocabulary", "setting": chosen[0], "vocabulary": head["vocabulary"], "rule": head["rule"],
                        "scored_hz": head["scored_hz"]},
                       int(head["vocabulary_size"]), head["rule"], int(head["scored_hz"]))


def _scored_hz(dataset: Dataset, setting: str) -> int | None:
    """The pose rate a setting's entries were scored at (its first file's first row)."""
    for path in dataset.files(TABLE):
        if _partition(path, "setting") == setting:
            rows = pq.read_table(path, columns=["scored_hz"]).slice(0, 1).to_pylist()
            if rows:
                return int(rows[0]["scored_hz"])
    return None


def _vocabulary_scenes(path: Path, split: str, metric: str) -> Iterator[SceneLabelSet]:
    table = read_validated(path, load_schema(TABLE), partitioned=True)
    for row in read_rows(table, split):
        yield SceneLabelSet(row.scene_token, row.values)


def pools_source(dataset: Dataset, metric: str, split: str | None = None, generator: str | None = None) -> LabelSource:
    """The pools of one generator scored with ``metric``: K = a scene's pool, EP official (paired with PDM-Closed)."""
    version = metric_version(metric)
    files = [p for p in dataset.checked_files(POOLS_TABLE) if split is None or _partition(p, "split") == split]
    generators = sorted({_partition(p, "generator", "") for p in files})  # "": a layout without the partition
    if generator is None and len(generators) > 1:
        raise ConfigError(f"{dataset.root}: pools of {len(generators)} generators ({generators}); choose one with --generator")
    files = tuple((p, _partition(p, "split")) for p in files if generator is None or _partition(p, "generator", "") == generator)
    if not files:
        raise NoDataError(f"{dataset.root}: no candidates{f' in split {split}' if split else ''}"
                          f"{f' of generator {generator}' if generator else ''}; run `clear-data pools` first")
    scored = pq.read_table(files[0][0], columns=[version.name]).column(version.name)
    if scored.null_count == len(scored):
        raise ConfigError(f"{dataset.root}: the pools were not scored with {version.name}; "
                          f"rerun `clear-data pools --metric {version.name}` (or both)")
    return LabelSource("pools", version.name, "official", files,
                       {"source": "pools", "generator": generator or generators[0] or None})


def _pool_scenes(path: Path, split: str, metric: str) -> Iterator[SceneLabelSet]:
    version = metric_version(metric)
    names = {n: f"{version.name}_{n}" for n in SCORE_COLUMNS if n in version.columns}
    names.update(score=version.name, progress_m=f"{version.name}_progress_m")
    table = read_validated(path, load_schema(POOLS_TABLE), partitioned=True,
                           columns=["scene_token", "scheme_id", "candidate_index", "poses", *names.values()])
    if table.num_rows == 0:
        return
    table = table.take(pc.sort_indices(table, sort_keys=[("scene_token", "ascending"), ("scheme_id", "ascending"),
                                                         ("candidate_index", "ascending")]))
    tokens = np.asarray(table.column("scene_token").to_pylist(), dtype=object)
    poses = list_array_to_numpy(table.column("poses"), (8, 3), f"{path}: poses")  # (R, 8, 3)
    values = {n: table.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for n, c in names.items()}
    starts = np.flatnonzero(np.r_[True, tokens[1:] != tokens[:-1]])
    ends = np.r_[starts[1:], len(tokens)]
    for a, b in zip(starts, ends):
        yield SceneLabelSet(str(tokens[a]), {n: v[a:b] for n, v in values.items()}, poses[a:b])
