"""Ingest: NAVSIM log pickles + nuPlan GeoPackages → frames, agents, traffic_lights, scenes, map_* tables.

One shard per log (named after the log) and one per map location; reruns skip complete shards.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from clear_data.errors import MapError, NoDataError
from clear_data.jobs import JobSummary, ShardResult, run_shards
from clear_data.maps.gpkg import GeoPackage, map_locations, map_tables
from clear_data.navsim import records
from clear_data.navsim.log import read_log
from clear_data.navsim.scenes import SceneFilter, cut_scenes
from clear_data.tables import Dataset, sha256_file

LOG_TABLES = ("frames", "agents", "traffic_lights", "scenes")
MAP_TABLES = ("map_lanes", "map_lane_connectors", "map_roadblocks", "map_roadblock_connectors",
              "map_baseline_paths", "map_stop_polygons", "map_areas")


@dataclass(frozen=True)
class IngestConfig:
    navsim_logs: Path
    maps_root: Path
    out: Path
    split: str | None = None  # default: each log's parent folder name
    workers: int = 1
    scene_filter: SceneFilter = field(default_factory=SceneFilter)
    progress: bool = True


def find_logs(navsim_logs: Path) -> list[Path]:
    navsim_logs = Path(navsim_logs)
    if not navsim_logs.is_dir():
        raise NoDataError(f"{navsim_logs}: --navsim-logs is not a directory")
    return sorted(navsim_logs.rglob("*.pkl"))


def log_shard_name(path: Path) -> str:
    return path.name.replace(".pkl", "")


def _ingest_log(shard: str, path: Path, split: str, out: Path, locations: frozenset[str], scene_filter: SceneFilter) -> ShardResult:
    dataset = Dataset(out)
    log = read_log(path)
    if log.map_location not in locations:
        raise MapError(f"{path}: map location {log.map_location!r} is not under --maps-root (have {sorted(locations)})")
    windows = cut_scenes(log, scene_filter)
    part = {"split": split}
    tables = {
        "frames": records.frames_table(log),
        "agents": records.agents_table(log),
        "traffic_lights": records.traffic_lights_table(log),
        "scenes": records.scenes_table(log, windows, scene_filter),
    }
    files = [dataset.write_shard(name, table, shard, part) for name, table in tables.items()]
    dataset.mark_done("ingest", shard, files, {"map_location": log.map_location, "split": split})
    return ShardResult(shard, "done", rows={f.table: f.rows for f in files}, extra={"map_location": log.map_location, "split": split})


def _ingest_map(location: str, gpkg_path: Path, out: Path) -> ShardResult:
    dataset = Dataset(out)
    tables = map_tables(GeoPackage(gpkg_path))
    files = [dataset.write_shard(name, tables[name], "map", {"location": location}) for name in MAP_TABLES]
    dataset.mark_done("ingest_maps", location, files)
    return ShardResult(location, "done", rows={f.table: f.rows for f in files})


def run(config: IngestConfig) -> JobSummary:
    logs = find_logs(config.navsim_logs)
    if not logs:
        raise NoDataError(f"{config.navsim_logs}: no *.pkl log files found (searched recursively)")
    locations = map_locations(config.maps_root)
    available = frozenset(loc for loc, m in locations.items() if m.gpkg.is_file())
    names = [log_shard_name(p) for p in logs]
    if len(set(names)) != len(names):
        raise NoDataError(f"{config.navsim_logs}: two log files share a name; one shard per log needs unique names")
    by_name = dict(zip(names, logs))
    splits = {n: config.split or by_name[n].parent.name for n in names}
    dataset = Dataset(config.out)
    done = {n: dataset.done_record("ingest", n) for n in names}
    summary = run_shards(
        "ingest logs",
        _dispatch_log,
        names,
        by_name, splits, Path(config.out), available, config.scene_filter,
        workers=config.workers, unit="log", progress=config.progress, complete=lambda n: done[n] is not None,
    )
    used = sorted({r.extra["map_location"] if r.status == "done" else done[r.shard]["map_location"]
                   for r in summary.results if r.status != "failed"})
    map_summary = run_shards(
        "ingest maps", _dispatch_map, used, {loc: locations[loc].gpkg for loc in used}, Path(config.out),
        workers=min(config.workers, len(used)) or 1, unit="map", progress=config.progress,
        complete=lambda loc: dataset.done_record("ingest_maps", loc) is not None,
    )
    summary = JobSummary("ingest", summary.results + map_summary.results, summary.seconds + map_summary.seconds)
    if summary.rows("scenes") == 0 and not _has_scenes(dataset):
        summary.results.append(ShardResult("(all logs)", "failed", error="zero scenes found: no window of "
                               f"{config.scene_filter.num_frames} frames with a route in any log"))
    inputs = {str(p): {"bytes": p.stat().st_size, "sha256": sha256_file(p)} for p in logs}
    inputs.update({str(locations[loc].gpkg): {"bytes": locations[loc].gpkg.stat().st_size,
                                              "sha256": sha256_file(locations[loc].gpkg)} for loc in used})
    if dataset.root.is_dir():
        dataset.update_manifest("ingest", {
            "navsim_logs": str(config.navsim_logs),
            "maps_root": str(config.maps_root),
            "scene_filter": {k: (sorted(v) if isinstance(v, frozenset) else v) for k, v in asdict(config.scene_filter).items()},
            "inputs": inputs,
            "failed": {r.shard: r.error for r in summary.failed},
        })
    return summary


def _has_scenes(dataset: Dataset) -> bool:
    import pyarrow.parquet as pq

    return any(pq.read_metadata(p).num_rows for p in dataset.files("scenes"))


def _dispatch_log(shard, by_name, splits, out, available, scene_filter):
    return _ingest_log(shard, by_name[shard], splits[shard], out, available, scene_filter)


def _dispatch_map(location, gpkgs, out):
    return _ingest_map(location, gpkgs[location], out)
