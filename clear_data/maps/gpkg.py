"""Read nuPlan map GeoPackages (through GDAL/pyogrio) into the map tables.

Geometry is reprojected to the CRS named in the ``meta`` layer (``projectedCoordSystem``), the
UTM frame of the logs, exactly as nuPlan's ``GPKGMapsDB.load_vector_layer`` does. Row order is
GeoPackage row order: PDM-Closed's graph searches break ties by it.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyogrio
import shapely

from clear_data.errors import MapError

MAP_VERSION = "nuplan-maps-v1.0"


@dataclass(frozen=True)
class MapLocation:
    location: str
    version: str
    gpkg: Path


def map_locations(maps_root: Path) -> dict[str, MapLocation]:
    """Locations listed in ``<maps_root>/nuplan-maps-v1.0.json`` whose GeoPackage exists."""
    maps_root = Path(maps_root)
    index = maps_root / f"{MAP_VERSION}.json"
    if not index.is_file():
        raise MapError(f"{index}: missing (--maps-root must be the folder holding {MAP_VERSION}.json)")
    try:
        meta = json.loads(index.read_text())
    except json.JSONDecodeError as exc:
        raise MapError(f"{index}: not valid JSON ({exc})") from None
    out = {}
    for location, entry in meta.items():
        version = str(entry["version"]) if isinstance(entry, dict) and "version" in entry else None
        if version is None:
            raise MapError(f"{index}: location {location!r} has no 'version'")
        out[location] = MapLocation(location, version, maps_root / location / version / "map.gpkg")
    return out


def _read_layer(path: Path, layer: str, target_crs: str) -> pa.Table:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        meta, table = pyogrio.read_arrow(path, layer=layer, return_fids=True)
    geom_name = meta.get("geometry_name") or "wkb_geometry"
    if geom_name in table.column_names:
        wkb = table.column(geom_name).combine_chunks()
        if meta.get("crs") and meta["crs"] != target_crs:
            wkb = pa.array(_reproject(np.asarray(wkb.to_pylist(), dtype=object), meta["crs"], target_crs), pa.binary())
        table = table.drop_columns([geom_name]).append_column("geometry", wkb.cast(pa.binary()))
    return table


def _reproject(wkb: np.ndarray, source: str, target: str) -> list[bytes]:
    from pyproj import Transformer

    transformer = Transformer.from_crs(source, target, always_xy=True)
    geoms = shapely.from_wkb(wkb)
    moved = shapely.transform(geoms, lambda xy: np.column_stack(transformer.transform(xy[:, 0], xy[:, 1])))
    return shapely.to_wkb(moved).tolist()


class GeoPackage:
    """One location's GeoPackage: layers as Arrow tables in the projected CRS, cached per layer."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise MapError(f"{self.path}: map GeoPackage missing")
        try:
            self.layers = {name for name, _ in pyogrio.list_layers(self.path)}
        except Exception as exc:  # GDAL raises its own DataSourceError family
            raise MapError(f"{self.path}: not a readable GeoPackage ({exc})") from None
        if "meta" not in self.layers:
            raise MapError(f"{self.path}: no 'meta' layer (projectedCoordSystem)")
        _, meta = pyogrio.read_arrow(self.path, layer="meta")
        pairs = dict(zip(meta.column("key").to_pylist(), meta.column("value").to_pylist()))
        if "projectedCoordSystem" not in pairs:
            raise MapError(f"{self.path}: layer 'meta' has no projectedCoordSystem")
        self.crs = pairs["projectedCoordSystem"]
        self._cache: dict[str, pa.Table] = {}

    def layer(self, name: str, required: bool = True) -> pa.Table | None:
        if name not in self._cache:
            if name not in self.layers:
                if required:
                    raise MapError(f"{self.path}: layer {name!r} missing")
                return None
            self._cache[name] = _read_layer(self.path, name, self.crs)
        return self._cache[name]


def _int(table: pa.Table, column: str, path: Path, layer: str) -> pa.Array:
    if column not in table.column_names:
        raise MapError(f"{path}: layer {layer!r} lacks column {column!r}")
    arr = table.column(column).combine_chunks()
    if pa.types.is_floating(arr.type):  # GDAL hands NULL integers back as NaN floats
        arr = pc.if_else(pc.is_nan(arr), pa.scalar(None, arr.type), arr)
    return arr.cast(pa.int64())


def _float(table: pa.Table, column: str) -> pa.Array:
    if column not in table.column_names:
        return pa.nulls(table.num_rows, pa.float64())
    arr = table.column(column).combine_chunks().cast(pa.float64())
    return pc.if_else(pc.is_nan(arr), pa.scalar(None, pa.float64()), arr)


def _lookup(keys: pa.Array, table: pa.Table, key_column: str, value_column: str = "geometry") -> pa.Array:
    """value_column of the first row of ``table`` whose key_column equals each key (null where absent)."""
    table_keys = table.column(key_column).combine_chunks()
    idx = pc.index_in(keys, value_set=table_keys)
    return pc.take(table.column(value_column).combine_chunks(), idx)


def _stop_lines(text: pa.Array) -> pa.Array:
    values = []
    for s in text.to_pylist():
        s = (s or "").replace(" ", "")
        values.append([int(v) for v in s.split(",") if v])
    return pa.array(values, pa.list_(pa.int64()))


AREA_LAYERS = ("intersections", "carpark_areas", "crosswalks", "walkways", "road_segments", "generic_drivable_areas")


def map_tables(gpkg: GeoPackage) -> dict[str, pa.Table]:
    """The map tables of one location (schemas/map_*.toml), without the ``location`` partition column."""
    p = gpkg.path
    lanes = gpkg.layer("lanes_polygons")
    conns = gpkg.layer("lane_connectors")
    conn_polys = gpkg.layer("gen_lane_connectors_scaled_width_polygons")
    blocks = gpkg.layer("lane_groups_polygons")
    block_conns = gpkg.layer("lane_group_connectors")
    baselines = gpkg.layer("baseline_paths")
    stops = gpkg.layer("stop_polygons", required=False)

    base_lane = _int(baselines, "lane_fid", p, "baseline_paths")
    base_conn = _int(baselines, "lane_connector_fid", p, "baseline_paths")
    base_lane_tbl = pa.table({"k": base_lane, "geometry": baselines.column("geometry")})
    base_conn_tbl = pa.table({"k": base_conn, "geometry": baselines.column("geometry")})
    conn_fid = conns.column("fid").combine_chunks()
    conn_poly_tbl = pa.table(
        {"k": _int(conn_polys, "lane_connector_fid", p, "gen_lane_connectors_scaled_width_polygons"), "geometry": conn_polys.column("geometry")}
    )
    lane_fid = _int(lanes, "lane_fid", p, "lanes_polygons")
    if not pc.all(pc.equal(lane_fid, lanes.column("fid").combine_chunks())).as_py():
        raise MapError(f"{p}: lanes_polygons.lane_fid must equal the fid of each row")

    out = {
        "map_lanes": pa.table(
            {
                "lane_id": lanes.column("fid").combine_chunks(),
                "roadblock_id": _int(lanes, "lane_group_fid", p, "lanes_polygons"),
                "lane_index": _int(lanes, "lane_index", p, "lanes_polygons"),
                "speed_limit_mps": _float(lanes, "speed_limit_mps"),
                "left_boundary_id": _int(lanes, "left_boundary_fid", p, "lanes_polygons"),
                "right_boundary_id": _int(lanes, "right_boundary_fid", p, "lanes_polygons"),
                "polygon": lanes.column("geometry").combine_chunks(),
                "baseline_path": _lookup(lanes.column("fid").combine_chunks(), base_lane_tbl, "k"),
            }
        ),
        "map_lane_connectors": pa.table(
            {
                "lane_connector_id": conn_fid,
                "exit_lane_id": _int(conns, "exit_lane_fid", p, "lane_connectors"),
                "entry_lane_id": _int(conns, "entry_lane_fid", p, "lane_connectors"),
                "roadblock_connector_id": _int(conns, "lane_group_connector_fid", p, "lane_connectors"),
                "intersection_id": _int(conns, "intersection_fid", p, "lane_connectors"),
                "speed_limit_mps": _float(conns, "speed_limit_mps"),
                "traffic_light_stop_line_ids": _stop_lines(conns.column("traffic_light_stop_line_fids").combine_chunks()
                                                           if "traffic_light_stop_line_fids" in conns.column_names
                                                           else pa.nulls(conns.num_rows, pa.string())),
                "polygon": _lookup(conn_fid, conn_poly_tbl, "k"),
                "line": conns.column("geometry").combine_chunks(),
                "baseline_path": _lookup(conn_fid, base_conn_tbl, "k"),
            }
        ),
        "map_roadblocks": pa.table(
            {"roadblock_id": blocks.column("fid").combine_chunks(), "polygon": blocks.column("geometry").combine_chunks()}
        ),
        "map_roadblock_connectors": pa.table(
            {
                "roadblock_connector_id": block_conns.column("fid").combine_chunks(),
                "from_roadblock_id": _int(block_conns, "from_lane_group_fid", p, "lane_group_connectors"),
                "to_roadblock_id": _int(block_conns, "to_lane_group_fid", p, "lane_group_connectors"),
                "intersection_id": _int(block_conns, "intersection_fid", p, "lane_group_connectors"),
                "polygon": block_conns.column("geometry").combine_chunks(),
            }
        ),
        "map_baseline_paths": pa.table(
            {
                "baseline_path_id": baselines.column("fid").combine_chunks(),
                "lane_id": base_lane,
                "lane_connector_id": base_conn,
                "line": baselines.column("geometry").combine_chunks(),
            }
        ),
    }
    stop_tbl = stops if stops is not None else pa.table({"fid": pa.array([], pa.int64()), "geometry": pa.array([], pa.binary())})
    out["map_stop_polygons"] = pa.table(
        {
            "stop_polygon_id": stop_tbl.column("fid").combine_chunks(),
            "stop_polygon_type": _int(stop_tbl, "stop_polygon_type_fid", p, "stop_polygons") if stops is not None else pa.array([], pa.int64()),
            "polygon": stop_tbl.column("geometry").combine_chunks(),
        }
    )
    areas = []
    for layer in AREA_LAYERS:
        t = gpkg.layer(layer, required=layer in ("intersections", "carpark_areas"))
        if t is None:
            continue
        areas.append(pa.table({"layer": pa.array([layer] * t.num_rows, pa.string()), "area_id": t.column("fid").combine_chunks(),
                               "polygon": t.column("geometry").combine_chunks()}))
    out["map_areas"] = pa.concat_tables(areas)
    for name, table in out.items():
        for col in ("polygon", "line"):
            if col in table.column_names and name != "map_lane_connectors" and table.column(col).null_count:
                raise MapError(f"{p}: {name} has rows without geometry")
    missing = pc.sum(pc.is_null(out["map_lane_connectors"].column("polygon"))).as_py()
    if missing:
        raise MapError(f"{p}: {missing} lane connectors have no gen_lane_connectors_scaled_width_polygons row")
    return out
