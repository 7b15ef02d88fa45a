"""DuckDB over a dataset: one view per declared table present on disk, plus a few joins.

Views are generated from ``schemas/``: partition columns get their declared types, so
``split`` or ``location`` behave like ordinary columns in SQL.
"""

from __future__ import annotations

import duckdb

from clear_data.tables.io import Dataset
from clear_data.tables.schema import load_schema

_DUCK_TYPES = {"string": "VARCHAR", "int64": "BIGINT", "int32": "INTEGER", "bool": "BOOLEAN", "float64": "DOUBLE"}

# Derived views: (name, needed tables, SQL).
DERIVED_VIEWS = (
    (
        "scene_frames",
        ("scenes",),
        """SELECT s.scene_token, s.split, s.log_name, f.pos - s.num_history_frames AS frame_offset, f.frame_token
           FROM scenes s, UNNEST(s.frame_tokens) WITH ORDINALITY AS f(frame_token, pos)""",
    ),
    (
        "scene_agents",
        ("scenes", "agents"),
        """SELECT sf.scene_token, sf.frame_offset, a.*
           FROM scene_frames sf JOIN agents a USING (frame_token)""",
    ),
    (
        "drivable_areas",
        ("map_areas",),
        """SELECT * FROM map_areas
           WHERE layer IN ('road_segments', 'intersections', 'generic_drivable_areas', 'carpark_areas')""",
    ),
)


def _literal(path: str) -> str:
    return "'" + path.replace("'", "''") + "'"


def connect(dataset: Dataset, database: str = ":memory:") -> duckdb.DuckDBPyConnection:
    con = duckdb.connect(database)
    present = set()
    for table in dataset.present_tables():
        schema = load_schema(table)
        dataset.scan(table)  # validates every shard footer against the declared schema
        glob = str(dataset.root / table / "**" / "*.parquet")
        if schema.partition_by:
            types = ", ".join(f"{k}: '{_DUCK_TYPES[_type_name(schema, k)]}'" for k in schema.partition_by)
            source = f"read_parquet({_literal(glob)}, hive_partitioning = true, hive_types = {{{types}}})"
        else:
            source = f"read_parquet({_literal(glob)})"
        columns = ", ".join(f'"{n}"' for n in schema.names)  # declared column order
        con.execute(f'CREATE VIEW "{table}" AS SELECT {columns} FROM {source}')
        present.add(table)
    for name, needs, sql in DERIVED_VIEWS:
        if set(needs) <= present:
            con.execute(f'CREATE VIEW "{name}" AS {sql}')
    return con


def _type_name(schema, column: str) -> str:
    arrow = schema.field(column).type
    return {"string": "string", "int64": "int64", "int32": "int32", "bool": "bool", "double": "float64"}[str(arrow)]


def query(dataset: Dataset, sql: str):
    """Run ``sql`` and return a pyarrow Table."""
    return connect(dataset).sql(sql).to_arrow_table()
