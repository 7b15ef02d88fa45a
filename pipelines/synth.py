"""Synth: write a synthetic NAVSIM-format world — nuPlan map GeoPackages for all four locations
and OpenScene log pickles — deterministic per seed (same seed, same bytes).

Layout: ``out/maps/nuplan-maps-v1.0.json``, ``out/maps/<location>/<version>/map.gpkg``,
``out/navsim_logs/<split>/<log_name>.pkl``, the camera images where the logs' ``cams`` entries
point (``out/sensor_blobs/<split>/<log>/<CAM>/<token>.jpg``, NAVSIM's layout; the front three
cameras by default) and ``out/synth_manifest.json`` (config, files, sha256). Log i is placed in location i mod 4 and depends only on (seed, i), so a larger world
extends a smaller one with the same seed.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clear_data.errors import ConfigError
from clear_data.synth.bystanders import walk_lines
from clear_data.synth.gpkg_writer import gpkg_path, write_gpkg, write_version_file
from clear_data.synth.lanenet import build_lanenet
from clear_data.synth.log_writer import CAMERAS, build_frames, write_log
from clear_data.synth.maps import build_map
from clear_data.synth.params import LOCATIONS, SynthParams
from clear_data.synth.render import FRONT_CAMERAS, NATIVE_SIZE, with_image_size, write_log_images
from clear_data.synth.world import simulate_log
from clear_data.tables import sha256_file

MANIFEST = "synth_manifest.json"
HISTORY, FUTURE = 4, 10  # NAVSIM navtrain/navtest scene windows


@dataclass(frozen=True)
class SynthConfig:
    out: Path
    logs: int = 8
    seed: int = 0
    frames: int = 40  # per log, 2 Hz
    split: str = "synthetic"
    workers: int = 1  # processes simulating logs (the output does not depend on it)
    images: bool = True  # render camera JPEGs (the pipelines up to pools never read them)
    image_size: tuple[int, int] = NATIVE_SIZE  # (width, height); the logs' cam_intrinsic describes this size
    cameras: tuple[str, ...] = FRONT_CAMERAS
    params: SynthParams = field(default_factory=SynthParams)

    def __post_init__(self) -> None:
        if self.logs < 0:
            raise ConfigError(f"--logs must be >= 0, got {self.logs}")
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.frames < HISTORY + FUTURE:
            raise ConfigError(f"frames must be >= {HISTORY + FUTURE} (one NAVSIM scene window), got {self.frames}")
        if min(self.image_size) < 16:
            raise ConfigError(f"--image-size must be at least 16x16, got {self.image_size[0]}x{self.image_size[1]}")
        unknown = set(self.cameras) - set(CAMERAS)
        if unknown:
            raise ConfigError(f"--cameras: unknown camera(s) {sorted(unknown)}; known: {', '.join(CAMERAS)}")


@dataclass(frozen=True)
class SynthSummary:
    out: Path
    maps: tuple[Path, ...]
    logs: tuple[Path, ...]
    images: int
    frames: int
    scenes: int  # windows of 4 history + 10 future frames, stride 1, current frame with a route
    seconds: float

    def __str__(self) -> str:
        return (f"synth: {len(self.logs)} logs, {self.frames} frames, {self.scenes} scenes (4+10 frames, stride 1), "
                f"{len(self.maps)} maps, {self.images} camera images in {self.seconds:.1f} s\n"
                f"  navsim logs: {self.out / 'navsim_logs'}\n  maps root:   {self.out / 'maps'}")


def _remove_stale(out: Path, keep: set[Path]) -> None:
    """Delete files a previous run listed in its manifest that this run does not write again."""
    manifest = out / MANIFEST
    if not manifest.is_file():
        return
    root = out.resolve()
    for rel in json.loads(manifest.read_text()).get("files", {}):
        path = out / rel
        if path not in keep and path.is_file() and root in path.resolve().parents:
            path.unlink()


def _write_one(world: dict, config: SynthConfig, i: int) -> tuple[Path, list[Path], int, int]:
    """Simulate and write log i and its images; returns (log path, image paths, frames, scenes).
    Depends only on (seed, i) and the image settings."""
    location = LOCATIONS[i % len(LOCATIONS)].name
    m, net, lines = world[location]
    content = simulate_log(m, net, lines, config.seed, i, config.frames, config.params)
    frames = with_image_size(build_frames(content), config.image_size)
    out = Path(config.out)
    path = write_log(out / "navsim_logs" / config.split / f"{content.log_name}.pkl", frames)
    images = (write_log_images(frames, m, out / "sensor_blobs" / config.split, config.cameras, config.image_size)
              if config.images else [])
    windows = range(0, len(frames) - (HISTORY + FUTURE) + 1)
    return path, images, len(frames), sum(bool(frames[w + HISTORY - 1]["roadblock_ids"]) for w in windows)


_WORKER_WORLD: dict = {}  # a worker process's copy of the maps (inherited through fork, never pickled)


def _init_worker(world: dict) -> None:
    _WORKER_WORLD.update(world)


def _write_in_worker(config: SynthConfig, i: int) -> tuple[Path, list[Path], int, int]:
    return _write_one(_WORKER_WORLD, config, i)


def run(config: SynthConfig) -> SynthSummary:
    start = time.perf_counter()
    out = Path(config.out)
    params = config.params
    maps_root = out / "maps"
    written: list[Path] = [write_version_file(maps_root)]
    map_paths, world = [], {}
    for k, location in enumerate(LOCATIONS):
        m = build_map(location, k, np.random.default_rng([config.seed, 0, k]), params)
        map_paths.append(write_gpkg(m, gpkg_path(maps_root, m)))
        world[location.name] = (m, build_lanenet(m), walk_lines(m))
    written += map_paths

    indices = range(config.logs)
    if config.workers > 1 and config.logs > 1:
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(min(config.workers, config.logs), mp_context=context,
                                 initializer=_init_worker, initargs=(world,)) as pool:
            results = list(pool.map(_write_in_worker, [config] * config.logs, indices))
    else:
        results = [_write_one(world, config, i) for i in indices]
    log_paths = [r[0] for r in results]
    image_paths = [p for r in results for p in r[1]]
    n_frames, n_scenes = sum(r[2] for r in results), sum(r[3] for r in results)
    written += log_paths + image_paths

    _remove_stale(out, set(written))
    manifest = {
        "config": {"logs": config.logs, "seed": config.seed, "frames": config.frames, "split": config.split,
                   "images": config.images, "image_size": list(config.image_size), "cameras": list(config.cameras),
                   "params": {k: v for k, v in vars(params).items()}},
        "files": {str(p.relative_to(out)): sha256_file(p) for p in written},
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return SynthSummary(out, tuple(map_paths), tuple(log_paths), len(image_paths), n_frames, n_scenes, time.perf_counter() - start)
