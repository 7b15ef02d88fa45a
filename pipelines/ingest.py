"""Ingest: NAVSIM log pickles + nuPlan GeoPackages → frames, agents, traffic_lights, scenes, map_* tables.

One shard per log and one per map location, each recording the sha256 of the file it came from:
a log replaced by different content under the same name is ingested again (and everything built
from it is retracted). A dataset holds one source (``--navsim-logs`` and ``--maps-root``): logs that
left the source folder are removed from the dataset, and ingesting another folder into it is
refused unless ``add`` says so. A log that cannot be read fails alone: its shard holds one
``failures`` row (stage ``ingest``), redone when the file changes.

Camera images are not read, only found: the ``cameras`` table records, per frame and camera, the
image path under ``--sensor-blobs`` (default: ``sensor_blobs/`` beside ``navsim_logs/``, NAVSIM's
layout) and whether it exists; a log's shard is redone when its image folder changes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from clear_data import __version__
from clear_data.errors import ClearDataError, ConfigError, MapError, NoDataError
from clear_data.jobs import JobSummary, SceneFailure, ShardResult, failures_table, run_shards
from clear_data.maps.gpkg import GeoPackage, map_locations, map_tables
from clear_data.maps.stage import INGEST_MAPS, MAP_SHARD, MAP_TABLES
from clear_data.navsim import records
from clear_data.navsim.cameras import cameras_table, image_root, images_digest
from clear_data.navsim.log import read_log
from clear_data.navsim.scenes import SceneFilter, cut_scenes
from clear_data.navsim.stage import INGEST, LOG_TABLES, log_shard_name
from clear_data.tables import Dataset, digest_json, sha256_file


@dataclass(frozen=True)
class IngestConfig:
    navsim_logs: Path
    maps_root: Path
    out: Path
    split: str | None = None  # default: each log's parent folder name
    workers: int = 1
    scene_filter: SceneFilter = field(default_factory=SceneFilter)
    add: bool = False  # allow a second source folder in the same dataset
    sensor_blobs: Path | None = None  # default: sensor_blobs/ beside navsim_logs/ when it exists
    progress: bool = True

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")


@dataclass(frozen=True)
class IngestSummary:
    logs: JobSummary
    maps: JobSummary
    scenes: int  # scenes in the dataset's complete log shards
    failed_logs: dict[str, str]  # log → error, for logs whose shard records a failure (this run or an earlier one)
    removed: list[str]  # shards retracted because their log left the source
    sensor_blobs: Path | None
    images: tuple[int, int]  # (camera entries whose image exists, camera entries) over the dataset's logs

    @property
    def exit_code(self) -> int:
        return 1 if self.failed_logs or self.logs.failed or self.maps.failed else 0

    def render(self) -> str:
        lines = [self.logs.render(LOG_TABLES)]
        lines += [f"  FAILED {log}: {error}" for log, error in self.failed_logs.items()]
        lines.append(self.maps.render(MAP_TABLES))
        if self.removed:
            lines.append(f"  removed {len(self.removed)} shards of logs no longer in the source: {', '.join(self.removed[:5])}")
        present, entries = self.images
        where = f"under {self.sensor_blobs}" if self.sensor_blobs else "(no sensor_blobs folder found; --sensor-blobs)"
        lines.append(f"  cameras: {present} of {entries} camera images present {where}")
        lines.append(f"ingest: {self.scenes} scenes in the dataset; {len(self.failed_logs)} logs failed (table failures, stage ingest)")
        return "\n".join(lines)


def find_logs(navsim_logs: Path) -> list[Path]:
    navsim_logs = Path(navsim_logs)
    if not navsim_logs.is_dir():
        raise NoDataError(f"{navsim_logs}: --navsim-logs is not a directory")
    return sorted(navsim_logs.rglob("*.pkl"))


def _ingest_log(shard: str, path: Path, split: str, root: Path, source: str, locations: frozenset[str],
                scene_filter: SceneFilter, sensor_blobs: Path | None, inputs: dict, progress) -> ShardResult:
    writer = Dataset(root).begin(INGEST.name, shard)
    part = {"split": split}
    try:
        log = read_log(path)
        if log.map_location not in locations:
            raise MapError(f"{path}: map location {log.map_location!r} is not under --maps-root (have {sorted(locations)})")
        windows = cut_scenes(log, scene_filter)
        tables = {"frames": records.frames_table(log), "agents": records.agents_table(log),
                  "traffic_lights": records.traffic_lights_table(log),
                  "scenes": records.scenes_table(log, windows, scene_filter),
                  "cameras": cameras_table(log.cameras, log.log_name, log.token, sensor_blobs, split)}
    except ClearDataError as exc:  # the log fails alone, recorded
        writer.write("failures", failures_table(shard, [SceneFailure(None, exc)]), {"stage": INGEST.name})
        writer.commit(inputs, {"split": split, "source": source, "failed": str(exc)})
        return ShardResult(shard, "done", rows={"failures": 1}, extra={"failed": str(exc)})
    files = [writer.write(name, table, part) for name, table in tables.items()]
    present = sum(tables["cameras"]["image_exists"].to_pylist())
    writer.commit(inputs, {"map_location": log.map_location, "split": split, "source": source, "scenes": len(windows),
                           "images": [present, tables["cameras"].num_rows]})
    return ShardResult(shard, "done", rows={f.table: f.rows for f in files}, extra={"map_location": log.map_location})


def _ingest_map(location: str, gpkg: Path, root: Path, inputs: dict, progress) -> ShardResult:
    writer = Dataset(root).begin(INGEST_MAPS.name, location)
    tables = map_tables(GeoPackage(gpkg))
    files = [writer.write(name, tables[name], {"location": location}, name=MAP_SHARD) for name in MAP_TABLES]
    writer.commit(inputs, {"gpkg": str(gpkg)})
    return ShardResult(location, "done", rows={f.table: f.rows for f in files})


def _check_source(dataset: Dataset, source: str, add: bool) -> None:
    others = sorted({m.extra.get("source") for m in dataset.markers(INGEST.name)} - {source, None})
    if others and not add:
        raise ConfigError(f"{dataset.root} holds logs ingested from {others[0]}; ingesting {source} would mix two "
                          "sources: use another --out, or pass --add to extend the dataset on purpose")


def run(config: IngestConfig) -> IngestSummary:
    logs = find_logs(config.navsim_logs)
    if not logs:
        raise NoDataError(f"{config.navsim_logs}: no *.pkl log files found (searched recursively)")
    source = str(Path(config.navsim_logs).resolve())
    dataset = Dataset(config.out)
    _check_source(dataset, source, config.add)
    names = [log_shard_name(p) for p in logs]
    if len(set(names)) != len(names):
        raise NoDataError(f"{config.navsim_logs}: two log files share a name; one shard per log needs unique names")
    locations = map_locations(config.maps_root)
    available = frozenset(loc for loc, m in locations.items() if m.gpkg.is_file())
    settings = digest_json({"scene_filter": {k: sorted(v) if isinstance(v, frozenset) else v
                                             for k, v in asdict(config.scene_filter).items()}, "split": config.split})
    by_name = dict(zip(names, logs))
    splits = {n: config.split or by_name[n].parent.name for n in names}
    sensor_blobs = config.sensor_blobs or image_root(config.navsim_logs)
    sensor_blobs = Path(sensor_blobs).resolve() if Path(sensor_blobs).is_dir() else None
    if config.sensor_blobs is not None and sensor_blobs is None:
        raise NoDataError(f"{config.sensor_blobs}: --sensor-blobs is not a directory")
    inputs = {n: {f"file:{p.name}": sha256_file(p), "config": settings, "code": __version__,
                  "images": images_digest(sensor_blobs, splits[n], n)} for n, p in by_name.items()}
    removed = [key for m in dataset.markers(INGEST.name) if m.extra.get("source") == source and m.shard not in by_name
               for key in dataset.retract(INGEST.name, m.shard)]
    jobs = run_shards(INGEST.name, _ingest_log_task, names, by_name, splits, dataset.root, source, available,
                      config.scene_filter, sensor_blobs, inputs, workers=config.workers, unit="log",
                      progress=config.progress, complete=lambda n: dataset.is_current(INGEST.name, n, inputs[n]))
    markers = [m for m in (dataset.marker(INGEST.name, n) for n in names) if m is not None]
    used = sorted({m.extra["map_location"] for m in markers if "map_location" in m.extra})
    map_inputs = {loc: {f"file:{loc}/map.gpkg": sha256_file(locations[loc].gpkg), "code": __version__} for loc in used}
    maps = run_shards(INGEST_MAPS.name, _ingest_map_task, used, {loc: locations[loc].gpkg for loc in used}, dataset.root,
                      map_inputs, workers=min(config.workers, max(len(used), 1)), unit="map", progress=config.progress,
                      complete=lambda loc: dataset.is_current(INGEST_MAPS.name, loc, map_inputs[loc]))
    failed = {m.shard: m.extra["failed"] for m in sorted(markers, key=lambda m: m.shard) if "failed" in m.extra}
    scenes = sum(m.extra.get("scenes", 0) for m in markers)
    if not scenes and not failed:
        raise NoDataError(f"{config.navsim_logs}: zero scenes found: no window of {config.scene_filter.num_frames} "
                          "frames with a route in any log")
    images = [m.extra.get("images", [0, 0]) for m in markers]
    dataset.update_manifest(INGEST.name, {"navsim_logs": source, "maps_root": str(Path(config.maps_root).resolve()),
                                          "sensor_blobs": None if sensor_blobs is None else str(sensor_blobs),
                                          "logs": len(names), "failed": sorted(failed)})
    return IngestSummary(jobs, maps, scenes, failed, removed, sensor_blobs,
                         (sum(i[0] for i in images), sum(i[1] for i in images)))


def _ingest_log_task(shard, by_name, splits, root, source, available, scene_filter, sensor_blobs, inputs, progress):
    return _ingest_log(shard, by_name[shard], splits[shard], root, source, available, scene_filter, sensor_blobs,
                       inputs[shard], progress)


def _ingest_map_task(location, gpkgs, root, inputs, progress):
    return _ingest_map(location, gpkgs[location], root, inputs[location], progress)
