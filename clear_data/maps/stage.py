"""The map part of ingest: one shard per nuPlan map location."""

from __future__ import annotations

from clear_data.jobs.stage import Stage

MAP_TABLES = ("map_lanes", "map_lane_connectors", "map_roadblocks", "map_roadblock_connectors",
              "map_baseline_paths", "map_stop_polygons", "map_areas")
INGEST_MAPS = Stage("ingest_maps", MAP_TABLES, "clear-data ingest")
MAP_SHARD = "map"  # the file name of every map table's shard inside its location partition
