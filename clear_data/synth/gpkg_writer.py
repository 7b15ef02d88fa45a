"""Write a SynthMap as a nuPlan map GeoPackage (through GDAL, via pyogrio's Arrow writer).

Layer names, column names/types and layer order follow the conformance maps
(../shared/conformance/set_a/maps) and ../shared/spec/nuplan-maps.md; ``fid`` is the GeoPackage
feature id. NULL integers stay NULL (nuPlan reads them back as NaN). GDAL stamps
``gpkg_contents.last_change`` with the current time unless ``OGR_CURRENT_DATE`` is set; we pin
it so the same world gives byte-identical files (and skip SQLite's fsyncs: the file is
written once, by us).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyogrio
import shapely

from clear_data.synth.params import LOCATIONS, MAP_VERSION, STOP_TRAFFIC_LIGHT
from clear_data.synth.records import SynthMap

FIXED_DATE = "2021-06-01T00:00:00.000Z"

# layer → (geometry type, [(column, arrow type)]); the order is the conformance maps' layer order
LAYERS: dict[str, tuple[str | None, list[tuple[str, pa.DataType]]]] = {
    "lanes_polygons": ("Polygon", [("lane_fid", pa.int64()), ("lane_group_fid", pa.int64()), ("lane_index", pa.int64()),
                                   ("speed_limit_mps", pa.float64()), ("left_boundary_fid", pa.int64()),
                                   ("right_boundary_fid", pa.int64()), ("from_edge_fid", pa.int64()),
                                   ("to_edge_fid", pa.int64()), ("lane_type_fid", pa.int64())]),
    "baseline_paths": ("LineString", [("lane_fid", pa.int64()), ("lane_connector_fid", pa.int64()),
                                      ("path_type_fid", pa.int64())]),
    "lane_connectors": ("LineString", [("exit_lane_fid", pa.int64()), ("entry_lane_fid", pa.int64()),
                                       ("exit_lane_group_fid", pa.int64()), ("entry_lane_group_fid", pa.int64()),
                                       ("lane_group_connector_fid", pa.int64()), ("intersection_fid", pa.int64()),
                                       ("speed_limit_mps", pa.float64()), ("traffic_light_stop_line_fids", pa.string()),
                                       ("turn_type_fid", pa.int64())]),
    "gen_lane_connectors_scaled_width_polygons": ("Polygon", [("lane_connector_fid", pa.int64()),
                                                              ("left_boundary_fid", pa.int64()),
                                                              ("right_boundary_fid", pa.int64())]),
    "lane_groups_polygons": ("Polygon", [("from_edge_fid", pa.int64()), ("to_edge_fid", pa.int64())]),
    "lane_group_connectors": ("Polygon", [("from_lane_group_fid", pa.int64()), ("to_lane_group_fid", pa.int64()),
                                          ("intersection_fid", pa.int64()), ("left_boundary_fid", pa.int64()),
                                          ("right_boundary_fid", pa.int64())]),
    "boundaries": ("LineString", [("boundary_type_fid", pa.int64())]),
    "intersections": ("Polygon", [("intersection_type_fid", pa.int64())]),
    "stop_polygons": ("Polygon", [("stop_polygon_type_fid", pa.int64()), ("lane_fid", pa.int64())]),
    "crosswalks": ("Polygon", []),
    "walkways": ("Polygon", []),
    "carpark_areas": ("Polygon", []),
    "generic_drivable_areas": ("Polygon", []),
    "road_segments": ("Polygon", []),
    "meta": (None, [("key", pa.string()), ("value", pa.string())]),
}


def _rows(m: SynthMap) -> dict[str, tuple[list[int], list, dict[str, list]]]:
    """Per layer: fids, local geometries and column values."""
    rb, conns = m.roadblocks, m.connectors
    lanes = [lane for block in rb for lane in block.lanes]
    lane_lines = [block.ref.offset(lane.offset) for block in rb for lane in block.lanes]
    n_l, n_c = len(lanes), len(conns)
    zeros = lambda n: [0] * n  # noqa: E731
    out = {
        "lanes_polygons": ([x.fid for x in lanes], [x.polygon for x in lanes], {
            "lane_fid": [x.fid for x in lanes], "lane_group_fid": [x.roadblock for x in lanes],
            "lane_index": [x.index for x in lanes], "speed_limit_mps": [x.speed_limit for x in lanes],
            "left_boundary_fid": [x.left_boundary for x in lanes], "right_boundary_fid": [x.right_boundary for x in lanes],
            "from_edge_fid": zeros(n_l), "to_edge_fid": zeros(n_l), "lane_type_fid": zeros(n_l)}),
        "baseline_paths": ([x.baseline_fid for x in lanes] + [c.baseline_fid for c in conns],
                           [shapely.LineString(p) for p in lane_lines] + [shapely.LineString(c.ref.xy) for c in conns], {
            "lane_fid": [x.fid for x in lanes] + [None] * n_c, "lane_connector_fid": [None] * n_l + [c.fid for c in conns],
            "path_type_fid": zeros(n_l + n_c)}),
        "lane_connectors": ([c.fid for c in conns], [shapely.LineString(c.ref.xy) for c in conns], {
            "exit_lane_fid": [rb[c.from_block].lanes[c.from_index].fid for c in conns],
            "entry_lane_fid": [rb[c.to_block].lanes[c.to_index].fid for c in conns],
            "exit_lane_group_fid": [rb[c.from_block].fid for c in conns],
            "entry_lane_group_fid": [rb[c.to_block].fid for c in conns],
            "lane_group_connector_fid": [c.roadblock_connector for c in conns],
            "intersection_fid": [c.intersection for c in conns],
            "speed_limit_mps": [None if np.isnan(c.speed_limit) else c.speed_limit for c in conns],
            "traffic_light_stop_line_fids": [str(c.stop_polygon) for c in conns],
            "turn_type_fid": [c.turn for c in conns]}),
        "gen_lane_connectors_scaled_width_polygons": ([c.polygon_fid for c in conns], [c.polygon for c in conns], {
            "lane_connector_fid": [c.fid for c in conns], "left_boundary_fid": [c.left_boundary for c in conns],
            "right_boundary_fid": [c.right_boundary for c in conns]}),
        "lane_groups_polygons": ([b.fid for b in rb], [b.polygon for b in rb],
                                 {"from_edge_fid": zeros(len(rb)), "to_edge_fid": zeros(len(rb))}),
        "lane_group_connectors": ([r.fid for r in m.roadblock_connectors], [r.polygon for r in m.roadblock_connectors], {
            "from_lane_group_fid": [rb[r.from_block].fid for r in m.roadblock_connectors],
            "to_lane_group_fid": [rb[r.to_block].fid for r in m.roadblock_connectors],
            "intersection_fid": [r.intersection for r in m.roadblock_connectors],
            "left_boundary_fid": zeros(len(m.roadblock_connectors)),
            "right_boundary_fid": zeros(len(m.roadblock_connectors))}),
        "boundaries": ([b.fid for b in m.boundaries], [shapely.LineString(b.line) for b in m.boundaries],
                       {"boundary_type_fid": [b.kind for b in m.boundaries]}),
        "intersections": ([i.fid for i in m.intersections], [i.polygon for i in m.intersections],
                          {"intersection_type_fid": zeros(len(m.intersections))}),
        "stop_polygons": ([s.fid for s in m.stop_polygons], [s.polygon for s in m.stop_polygons], {
            "stop_polygon_type_fid": [STOP_TRAFFIC_LIGHT] * len(m.stop_polygons),
            "lane_fid": [s.lane for s in m.stop_polygons]}),
        "crosswalks": ([c.fid for c in m.crosswalks], [c.polygon for c in m.crosswalks], {}),
    }
    for layer in ("walkways", "carpark_areas", "generic_drivable_areas", "road_segments"):
        areas = [a for a in m.areas if a.layer == layer]
        out[layer] = ([a.fid for a in areas], [a.polygon for a in areas], {})
    out["meta"] = ([1, 2, 3], None, {"key": ["projectedCoordSystem", "version", "location"],
                                     "value": [f"EPSG:{m.epsg}", m.version, m.location]})
    return out


def layer_tables(m: SynthMap) -> dict[str, pa.Table]:
    """Arrow table per layer in UTM coordinates: ``fid``, the columns, then ``geom`` (WKB)."""
    tables = {}
    for layer, (fids, geoms, values) in _rows(m).items():
        geom_type, columns = LAYERS[layer]
        data = {"fid": pa.array(fids, pa.int64())}
        for name, dtype in columns:
            data[name] = pa.array(values[name], dtype)
        if geom_type is not None:
            moved = shapely.transform(np.asarray(geoms, dtype=object), lambda xy: xy + m.origin)
            data["geom"] = pa.array(shapely.to_wkb(moved), pa.binary())
        tables[layer] = pa.table(data)
    return tables


def write_gpkg(m: SynthMap, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    options = {"OGR_CURRENT_DATE": FIXED_DATE, "OGR_SQLITE_SYNCHRONOUS": "OFF"}
    previous = {key: pyogrio.get_gdal_config_option(key) for key in options}
    pyogrio.set_gdal_config_options(options)
    try:
        for k, (layer, table) in enumerate(layer_tables(m).items()):
            geom_type = LAYERS[layer][0]
            kwargs = {"geometry_name": "geom", "geometry_type": geom_type, "crs": f"EPSG:{m.epsg}"} if geom_type else {}
            pyogrio.write_arrow(table, path, layer=layer, driver="GPKG", append=k > 0, layer_options={"FID": "fid"},
                                **kwargs)
    finally:
        pyogrio.set_gdal_config_options(previous)
    return path


def write_version_file(maps_root: Path) -> Path:
    """``nuplan-maps-v1.0.json``: {location: {version, layers: {}}} for all four nuPlan locations."""
    path = Path(maps_root) / f"{MAP_VERSION}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({loc.name: {"version": loc.version, "layers": {}} for loc in LOCATIONS}, indent=1) + "\n")
    return path


def gpkg_path(maps_root: Path, m: SynthMap) -> Path:
    return Path(maps_root) / m.location / m.version / "map.gpkg"
