"""Features stage: per scene the token grid the planner's networks cross-attend to → table ``features``.

``bev`` rasterises the ingest tables around the ego (clear_data.features.bev; the default for the
synthetic world, whose images a random frozen backbone says little about). ``vjepa2`` runs a frozen
V-JEPA 2 checkpoint from a local directory over the scene's front-camera clip
(clear_models.features.vjepa2), batched, without gradients, on CPU or GPU, in this process.

One shard per log; its inputs are the log's ingest shard and the encoder settings (for vjepa2 the
checkpoint's hash), so a new checkpoint redoes every shard. A scene whose images are missing fails
alone (table ``failures``, stage ``features_vjepa2``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from clear_data import __version__
from clear_data.errors import ClearDataError, ConfigError, NoDataError
from clear_data.features.bev import BevConfig
from clear_data.features.clips import ClipReader, ClipSpec
from clear_data.features.table import TABLE, SceneFeatures, features_stage, features_table
from clear_data.features.views import bev_features
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, plan_inputs, run_shards
from clear_data.maps.api import MapCache
from clear_data.navsim.stage import INGEST, log_shards
from clear_data.tables import Dataset, digest_json


@dataclass(frozen=True)
class FeaturesConfig:
    dataset: Path
    encoder: str = "bev"  # bev | vjepa2
    checkpoint: Path | None = None  # vjepa2: a V-JEPA 2 training checkpoint (.pt) or transformers directory
    frames: int | None = None  # vjepa2: history frames per clip, the current one last (None: the preset's)
    stitched: bool = False  # vjepa2: the L0-F0-R0 panorama instead of CAM_F0
    pool: tuple[int, int, int] | None = None  # vjepa2: average-pool the (t, h, w) token grid to this size
    batch_size: int = 8  # vjepa2: clips per forward pass
    device: str = "cpu"  # vjepa2: cpu | cuda | cuda:N (clear_models.device)
    workers: int = 1  # bev: processes, one log each at a time
    bev: BevConfig = field(default_factory=BevConfig)
    progress: bool = True
    dtype: str = "float32"  # vjepa2: the encoder's weights and inputs (bfloat16 halves the memory)
    preprocess: str = "vjepa2"  # vjepa2: the preset (clear_models.features.vjepa2.PRESETS): vjepa2 | drive-jepa

    def __post_init__(self) -> None:
        stage = features_stage(self.encoder)  # checks the name
        from clear_models.features.vjepa2 import preset

        if self.frames is None:
            object.__setattr__(self, "frames", preset(self.preprocess).frames)
        if self.encoder == "vjepa2":
            if self.checkpoint is None:
                raise ConfigError("--encoder vjepa2 needs --checkpoint FILE.pt or DIR (a V-JEPA 2 / Drive-JEPA checkpoint)")
            if not Path(self.checkpoint).exists():
                raise ConfigError(f"--checkpoint {self.checkpoint}: no such file or directory")
            if self.workers != 1:
                raise ConfigError(f"{stage.name} runs in one process (torch uses the cores); got --workers {self.workers}")
        elif self.checkpoint is not None:
            raise ConfigError("--checkpoint is for --encoder vjepa2; bev has no weights")
        if self.frames < 1 or self.batch_size < 1 or self.workers < 1:
            raise ConfigError(f"--frames, --batch-size and --workers must be >= 1, got {self.frames}, {self.batch_size}, "
                              f"{self.workers}")


@dataclass(frozen=True)
class FeaturesSummary:
    jobs: JobSummary
    encoder: str
    scenes: int  # scenes encoded in this run
    failed_scenes: int
    shape: tuple[int, int] | None  # (T, D)

    @property
    def exit_code(self) -> int:
        return 1 if self.jobs.failed or self.failed_scenes else 0

    def render(self) -> str:
        lines = [self.jobs.render([TABLE, "failures"])]
        rate = f", {self.scenes / self.jobs.seconds:.1f} scenes/s" if self.scenes and self.jobs.seconds > 0 else ""
        shape = f" of {self.shape[0]} × {self.shape[1]} tokens" if self.shape else ""
        lines.append(f"features ({self.encoder}): {self.scenes} scenes encoded{shape}{rate}")
        if self.failed_scenes:
            lines.append(f"  {self.failed_scenes} scenes failed (table failures, stage features_{self.encoder})")
        return "\n".join(lines)


def _vjepa2_features(encoder, dataset: Dataset, split: str, log: str, spec: ClipSpec, batch_size: int,
                     progress) -> tuple[list[SceneFeatures], list[SceneFailure]]:
    reader = ClipReader(dataset, split, log, spec)
    scenes = dataset.read_shard("scenes", log, {"split": split},
                                columns=["scene_token", "frame_tokens", "num_history_frames"])
    rows, failures, batch = [], [], []

    def flush() -> None:
        if batch:
            tokens = encoder.encode(np.stack([clip for _, clip in batch]))  # (B, N, D)
            rows.extend(SceneFeatures(c.scene_token, c.frame_tokens, t) for (c, _), t in zip(batch, tokens))
            progress(len(batch))
            batch.clear()

    for clip in reader.scene_clips(scenes):
        try:
            batch.append((clip, reader.clip(clip)))
        except ClearDataError as exc:
            failures.append(SceneFailure(clip.scene_token, exc))
            progress(1)
        if len(batch) == batch_size:
            flush()
    flush()
    return rows, failures


def features_log(shard: str, root: Path, split: str, config: FeaturesConfig, encoder, checkpoint: str, inputs: dict,
                 progress) -> ShardResult:
    dataset = Dataset(root)
    stage = features_stage(config.encoder)
    start = time.perf_counter()
    if config.encoder == "bev":
        rows, failures = bev_features(dataset, split, shard, config.bev, MapCache(dataset)), []
        progress(len(rows))
    else:
        rows, failures = _vjepa2_features(encoder, dataset, split, shard, ClipSpec(config.frames, config.stitched),
                                          config.batch_size, progress)
    writer = dataset.begin(stage.name, shard)
    table = features_table(rows, shard, config.encoder, checkpoint)
    writer.write(TABLE, table, {"encoder": config.encoder, "split": split})
    writer.write("failures", failures_table(shard, failures), {"stage": stage.name})
    shape = [int(v) for v in rows[0].tokens.shape] if rows else None
    writer.commit(inputs, {"scenes": len(rows), "failed": len(failures), "shape": shape, "checkpoint": checkpoint})
    return ShardResult(shard, "done", rows={TABLE: len(rows), "failures": len(failures)},
                       extra={"scenes": len(rows), "failed": len(failures), "shape": shape,
                              "compute_seconds": time.perf_counter() - start})


def _dispatch(shard, root, logs, config, encoder, checkpoint, inputs, progress):
    return features_log(shard, root, logs[shard][0], config, encoder, checkpoint, inputs[shard], progress)


def run(config: FeaturesConfig) -> FeaturesSummary:
    dataset = Dataset(config.dataset)
    stage = features_stage(config.encoder)
    logs = log_shards(dataset)
    if not logs:
        raise NoDataError(f"{dataset.root}: no ingested logs with scenes; run `{INGEST.command}` first")
    encoder = None
    if config.encoder == "bev":
        checkpoint = "bev:" + digest_json(asdict(config.bev))[:16]
        settings = {"encoder": "bev", "bev": asdict(config.bev)}
    else:
        from clear_models.features.vjepa2 import VJepa2Encoder

        encoder = VJepa2Encoder(config.checkpoint, config.device, squash=config.stitched, pool=config.pool,
                                dtype=config.dtype, preprocess=config.preprocess)
        checkpoint = encoder.hash
        settings = {"encoder": "vjepa2", "checkpoint": checkpoint, "frames": config.frames, "stitched": config.stitched,
                    "pool": config.pool}
        if config.dtype != "float32":  # float32 shards made before dtypes existed stay current
            settings["dtype"] = config.dtype
        if config.preprocess != "vjepa2":  # likewise the square preset's
            settings["preprocess"] = config.preprocess
    shards = sorted(logs)
    inputs, blocked = plan_inputs(shards, lambda s: {**dataset.upstream(INGEST.name, s, INGEST.command),
                                                     "config": digest_json(settings), "code": __version__})
    weights = {s: dataset.marker(INGEST.name, s).extra.get("scenes", 1) for s in shards}
    jobs = run_shards(stage.name, _dispatch, shards, dataset.root, logs, config, encoder, checkpoint, inputs,
                      workers=config.workers, unit="scene", weights=weights, blocked=blocked, progress=config.progress,
                      complete=lambda s: dataset.is_current(stage.name, s, inputs[s]))
    dataset.update_manifest(stage.name, {**settings, "failed": {r.shard: r.error for r in jobs.failed}})
    done = jobs.done
    shape = next((tuple(r.extra["shape"]) for r in done if r.extra.get("shape")), None)
    return FeaturesSummary(jobs, config.encoder, sum(r.extra.get("scenes", 0) for r in done),
                           sum(r.extra.get("failed", 0) for r in done), shape)
