"""Label files in the layouts the field's training code loads, from a :class:`LabelSource`.

What each consumer reads (checked against its code; see the README section for the commands),
at the paths of its default configs under ``--out`` (``LAYOUTS``):

* ``gtrs`` — GTRS-Dense / Hydra-MDP / ZTRS / DriveSuprim: ``pickle.load`` of one dict, token →
  {9 keys: (K,) float16} (ZTRS ``pdm_score_full_v2``; the agent indexes
  ``vocab_pdm_score_full[token][key]`` for every token of a batch and maps NC/DDC 0.5 → 0 itself)
  at ``traj_pdm_v2/ori/navtrain_{K}.pkl`` (their ``pdm_gt_path`` under ``$OPENSCENE_DATA_ROOT``;
  GTRS-Aug's ``ori_vocab_pdm_score_full_path`` under ``$NAVSIM_TRAJPDM_ROOT``), and the vocabulary
  ``traj_final/{K}.npy`` (their ``vocab_path`` under ``$NAVSIM_DEVKIT_ROOT``): float32 (K, 40, 3) at
  10 Hz. ``--shards N`` writes ``_sub{i}`` files, merged by dict union as their
  ``merge_subsets.py`` does;
* ``wote`` — ``np.load(path, allow_pickle=True).item()``: token → {'valid': True,
  'trajectory_scores': [one dict of 7 (K,) float64 arrays]}, beside ``trajectory_anchors_{K}.npy``
  (K, 8, 3) float32 (``WoTE_targets.py`` reads NC, DAC, EP, TTC, comfort), both in
  ``dataset/extra_data/planning_vb/`` (the WoTE repository's paths);
* ``goalflow`` — one ``dac_label/{token}.gz.npz`` per token whose first member (``array1``) is the
  (K,) DAC label (``load_feature_from_npz`` casts it to float32; pass ``dac_label_path=OUT/dac_label``),
  beside ``data/cluster_points_{K}_.npy`` (its ``voc_path`` under ``$NAVSIM_DEVKIT_ROOT``), the (K, 3)
  goal points. From a vocabulary the label is the goal-point DAC (``goal_dac``, as
  ``run_dac_score.py``); from pools the trajectory DAC (the only one a pool has).

Pools (K = the scene's pool) write the same label files plus ``trajectories_{K}.pkl``: token →
(K, 8, 3) float32 2 Hz poses, since every scene has its own candidates. Every file is written
under a temporary name and renamed; the bytes depend only on the labels. ``export_{format}.json``
beside them records the source setting, the notes and the files.
"""

from __future__ import annotations

import io
import os
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data import __version__
from clear_data.errors import ConfigError
from clear_data.labels.pickles import DictStream, npy_object_prefix
from clear_data.labels.sources import LabelSource, SceneLabelSet
from clear_data.tables import atomic_write_bytes, write_json

GTRS_KEYS = (("no_at_fault_collisions", "nc"), ("drivable_area_compliance", "dac"), ("driving_direction_compliance", "ddc"),
             ("traffic_light_compliance", "tlc"), ("ego_progress", "ep"), ("time_to_collision_within_bound", "ttc"),
             ("lane_keeping", "lk"), ("history_comfort", "hc"), ("pdm_score", "score"))
WOTE_KEYS = (("no_at_fault_collisions", "nc"), ("drivable_area_compliance", "dac"), ("driving_direction_compliance", "ddc"),
             ("ego_progress", "ep"), ("time_to_collision_within_bound", "ttc"), ("comfort", "comfort"), ("score", "score"))


@dataclass(frozen=True)
class ExportFormat:
    name: str
    metric: str | None  # the metric whose sub-scores its keys are (None: either)
    convention: str | None  # the EP mode of the consumer's own label generator (None: it reads no EP)
    shardable: bool  # --shards N applies
    prefer: tuple[str, ...] = ()  # setting parts to prefer when several fit (its own generator's choices)
    rule: str | None = None  # the label rule of its own generator (None: it reads no aggregate)
    prefer_hz: int | None = None  # the pose rate of its own vocabulary, preferred when several settings fit (0: goal points)


FORMATS = {f.name: f for f in (ExportFormat("gtrs", "epdms", "gen_gt", True, ("gen_gt", "hf_on", "ec_none", "ztrs"), "ztrs"),
                               ExportFormat("wote", "pdms", "pool", True, ("pool", "wote"), "wote"),
                               ExportFormat("goalflow", None, None, False, prefer_hz=0))}
# where each file goes under --out: the consumer's default config paths (relative to the env roots named above)
LAYOUTS = {"gtrs": {"labels": "traj_pdm_v2/ori/navtrain_{k}{sub}.pkl", "vocabulary": "traj_final/{k}.npy",
                    "trajectories": "traj_pdm_v2/ori/trajectories_{k}.pkl"},
           "wote": {"labels": "dataset/extra_data/planning_vb/formatted_pdm_score_{k}{sub}.npy",
                    "vocabulary": "dataset/extra_data/planning_vb/trajectory_anchors_{k}.npy",
                    "trajectories": "dataset/extra_data/planning_vb/trajectories_{k}.pkl"},
           "goalflow": {"labels": "dac_label/{token}.gz.npz", "vocabulary": "data/cluster_points_{k}_.npy",
                        "trajectories": "data/trajectories_{k}.pkl"}}


@dataclass(frozen=True)
class VocabularyFiles:
    """The vocabulary an export writes beside its labels (None for pools)."""

    poses: np.ndarray  # (K, 8, 3) 2 Hz, as scored
    source_poses: np.ndarray  # (K, 4·hz, 3)
    source_hz: int


@dataclass(frozen=True)
class ExportResult:
    format: str
    out: Path
    tokens: int
    size: int  # K
    files: tuple[str, ...]  # written, relative to out (goalflow: the shared ones; plus one per token)
    notes: tuple[str, ...]


def gtrs_entry(labels: SceneLabelSet) -> dict[str, np.ndarray]:
    """One token's value of the GTRS/ZTRS pickle: the 9 keys, (K,) float16, in ``pdm_score_full_v2`` order."""
    return {key: np.asarray(labels.values[name]).astype(np.float16) for key, name in GTRS_KEYS}


def wote_entry(labels: SceneLabelSet) -> dict:
    """One token's value of WoTE's ``formatted_pdm_score``: valid flag and a one-element list of (K,) float64 arrays."""
    return {"valid": True,
            "trajectory_scores": [{key: np.asarray(labels.values[name], dtype=np.float64) for key, name in WOTE_KEYS}]}


def goalflow_label(labels: SceneLabelSet) -> np.ndarray:
    """GoalFlow's ``array1``: goal-point DAC of a vocabulary, trajectory DAC of a pool.  → (K,) float64"""
    name = "goal_dac" if "goal_dac" in labels.values else "dac"
    return np.asarray(labels.values[name], dtype=np.float64)


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """``np.savez_compressed`` bytes with fixed member timestamps (so the same arrays give the same file)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, npy_bytes(array))
    return buffer.getvalue()


class _Staged:
    """Files written under temporary names in ``out`` and renamed together by ``commit`` (removed on failure)."""

    def __init__(self, out: Path):
        self.out, self.files = Path(out), {}
        self.out.mkdir(parents=True, exist_ok=True)

    def open(self, name: str):
        target = self.out / name
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.parent / f".{target.name}.{uuid.uuid4().hex[:12]}.tmp"
        handle = os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb")  # the umask applies
        self.files[name] = (tmp, handle)
        return handle

    def commit(self) -> tuple[str, ...]:
        for name, (tmp, handle) in self.files.items():
            handle.close()
            os.replace(tmp, self.out / name)
        return tuple(sorted(self.files))

    def discard(self) -> None:
        for tmp, handle in self.files.values():
            handle.close()
            tmp.unlink(missing_ok=True)


def _shard_of(index: int, total: int, shards: int) -> int:
    """Contiguous shards of the token order, sizes differing by at most one."""
    return min(shards - 1, index * shards // max(total, 1))


def _names(fmt: str, k: int, shards: int) -> list[str]:
    pattern = LAYOUTS[fmt]["labels"]
    return [pattern.format(k=k, sub="")] if shards == 1 else [pattern.format(k=k, sub=f"_sub{i + 1}") for i in range(shards)]


def _notes(fmt: ExportFormat, source: LabelSource) -> tuple[str, ...]:
    notes = []
    if fmt.convention is not None and source.progress_mode != fmt.convention:
        notes.append(f"EP mode {source.progress_mode}: {fmt.name}'s own labels use {fmt.convention}"
                     + (" (score-vocabulary --progress-mode " + fmt.convention + ")" if source.kind == "vocabulary" else ""))
    if fmt.name == "gtrs" and source.kind == "vocabulary" and "-ec_none-" not in source.describe["setting"]:
        notes.append("pdm_score includes EC (the GTRS/ZTRS pdm_score has none: --ec none)")
    if fmt.rule is not None and source.kind == "vocabulary" and source.rule != fmt.rule:
        notes.append(f"label rule {source.rule}: {fmt.name}'s own generator writes rule {fmt.rule} "
                     f"(score-vocabulary --rule {fmt.rule})")
    return tuple(notes)


def check_export(fmt_name: str, source: LabelSource, vocabulary: VocabularyFiles | None, shards: int) -> ExportFormat:
    """The format, or a named error if ``source`` cannot be written in it (before any file is opened)."""
    fmt = FORMATS[fmt_name]
    if fmt.metric is not None and source.metric != fmt.metric:
        raise ConfigError(f"--format {fmt.name} needs {fmt.metric} labels (its keys are {fmt.metric} sub-scores), "
                          f"the source holds {source.metric}")
    if shards < 1 or (shards > 1 and not fmt.shardable):
        raise ConfigError(f"--shards {shards}: {fmt.name} takes --shards >= 1" + ("" if fmt.shardable else " only as 1"))
    if (vocabulary is None) != (source.kind == "pools"):
        raise ConfigError("export: a vocabulary source needs its vocabulary, a pools source none")
    if source.kind == "vocabulary" and source.scored_hz == 0 and fmt.name != "goalflow":
        raise ConfigError(f"--format {fmt.name}: setting {source.describe['setting']} holds goal points, which have only "
                          "the goal-DAC label (--format goalflow)")
    return fmt


def export_labels(fmt_name: str, source: LabelSource, out: Path, vocabulary: VocabularyFiles | None = None,
                  shards: int = 1, progress=lambda n=1: None) -> ExportResult:
    """Write ``source`` in format ``fmt_name`` under ``out``; ``vocabulary`` for a vocabulary source."""
    fmt = check_export(fmt_name, source, vocabulary, shards)
    staged = _Staged(out)
    try:
        tokens, size = _write(fmt, source, staged, vocabulary, shards, progress)
        files = staged.commit()
    except BaseException:
        staged.discard()
        raise
    notes = _notes(fmt, source)
    record = f"export_{fmt.name}.json"  # one per format: several consumers' files may share an --out root
    write_json(Path(out) / record, {"format": fmt.name, **source.describe, "metric": source.metric,
                                           "progress_mode": source.progress_mode, "tokens": tokens, "size": size,
                                           "files": list(files), "notes": list(notes), "code_version": __version__})
    return ExportResult(fmt.name, Path(out), tokens, size, files + (record,), notes)


def _write(fmt: ExportFormat, source: LabelSource, staged: _Staged, vocabulary: VocabularyFiles | None, shards: int,
           progress) -> tuple[int, int]:
    k = source.vocabulary_size if vocabulary is not None else None
    total = source.scene_count()
    streams, trajectories, seen = None, None, set()
    for i, labels in enumerate(source.scenes()):
        size = len(labels.values["score"])
        if k is None:
            k = size
        if size != k:
            raise ConfigError(f"scene {labels.scene_token}: {size} labels, the others {k}; {fmt.name} needs one K for "
                              "every token (pools of one grid)")
        if labels.scene_token in seen:
            raise ConfigError(f"scene {labels.scene_token}: labelled twice (in two splits?); export one with --split")
        seen.add(labels.scene_token)
        if streams is None and fmt.name != "goalflow":
            prefix, suffix = npy_object_prefix() if fmt.name == "wote" else (b"\x80\x03", b".")
            streams = [DictStream(staged.open(name), prefix, suffix) for name in _names(fmt.name, k, shards)]
        if trajectories is None and labels.poses is not None:
            trajectories = DictStream(staged.open(LAYOUTS[fmt.name]["trajectories"].format(k=k)))
        if fmt.name == "gtrs":
            streams[_shard_of(i, total, shards)].add(labels.scene_token, gtrs_entry(labels))
        elif fmt.name == "wote":
            streams[_shard_of(i, total, shards)].add(labels.scene_token, wote_entry(labels))
        else:
            path = staged.out / LAYOUTS["goalflow"]["labels"].format(token=labels.scene_token)
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, npz_bytes(array1=goalflow_label(labels)))
        if trajectories is not None:
            trajectories.add(labels.scene_token, labels.poses.astype(np.float32))
        progress(1)
    for stream in (streams or []) + ([trajectories] if trajectories else []):
        stream.close()
    if vocabulary is not None:
        _write_vocabulary(fmt.name, vocabulary, staged, k)
    return len(seen), k or 0


def _write_vocabulary(fmt: str, vocabulary: VocabularyFiles, staged: _Staged, k: int) -> None:
    """The vocabulary in the consumer's own layout beside its labels."""
    from clear_data.trajectory.imports import upsample_to_10hz

    name = LAYOUTS[fmt]["vocabulary"].format(k=k)
    if fmt == "gtrs":  # traj_final/{K}.npy: float32 (K, 40, 3), 10 Hz
        poses = vocabulary.source_poses if vocabulary.source_hz == 10 else upsample_to_10hz(vocabulary.poses)
        staged.open(name).write(npy_bytes(poses.astype(np.float32)))
    elif fmt == "wote":  # trajectory_anchors_{K}.npy: float32 (K, 8, 3), 2 Hz
        staged.open(name).write(npy_bytes(vocabulary.poses.astype(np.float32)))
    else:  # cluster_points_{K}_.npy: (K, 3) goal points (an imported file's own, else the final poses)
        goals = vocabulary.source_poses[:, -1] if vocabulary.source_hz == 0 else vocabulary.poses[:, -1]
        staged.open(name).write(npy_bytes(goals.astype(np.float64)))
