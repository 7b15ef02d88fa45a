"""DuckDB over a dataset: one view per declared table with complete shards, plus a few joins and
``train_log`` (every training run's log).

Views are generated from ``schemas/`` over the files that valid markers list (never a staged or
stale shard); partition columns get their declared types, so ``split`` or ``location`` behave
like ordinary columns in SQL.
"""

from __future__ import annotations

import duckdb
import pyarrow.parquet as pq

from clear_data.errors import ConfigError, NoDataError, QueryError
from clear_data.tables.dataset import Dataset
from clear_data.tables.schema import load_schema

TRAIN_LOGS = "models/*/*/train_log.parquet"  # one per training run (clear_models.train.log)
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
    if not dataset.root.is_dir():
        raise NoDataError(f"{dataset.root}: no such dataset directory")
    con = duckdb.connect(database)
    present = set()
    for table, paths in dataset.committed().items():
        schema = load_schema(table)
        files = "[" + ", ".join(_literal(str(p)) for p in dataset.checked_files(table, paths)) + "]"
        if schema.partition_by:
            types = ", ".join(f"{k}: '{_DUCK_TYPES[_type_name(schema, k)]}'" for k in schema.partition_by)
            source = f"read_parquet({files}, hive_partitioning = true, hive_types = {{{types}}})"
        else:
            source = f"read_parquet({files})"
        columns = ", ".join(f'"{n}"' for n in schema.names)  # declared column order
        con.execute(f'CREATE VIEW "{table}" AS SELECT {columns} FROM {source}')
        present.add(table)
    for name, needs, sql in DERIVED_VIEWS:
        if set(needs) <= present:
            con.execute(f'CREATE VIEW "{name}" AS {sql}')
    logs = sorted(dataset.root.glob(TRAIN_LOGS))
    if logs:
        schema = load_schema("train_log")
        for path in logs:
            schema.check_read(pq.read_schema(path), str(path), partitioned=False)
        files = "[" + ", ".join(_literal(str(p)) for p in logs) + "]"
        con.execute(f'CREATE VIEW "train_log" AS SELECT {", ".join(schema.names)} FROM read_parquet({files})')
    return con


def _type_name(schema, column: str) -> str:
    arrow = schema.field(column).type
    return {"string": "string", "int64": "int64", "int32": "int32", "bool": "bool", "double": "float64"}[str(arrow)]


def query(dataset: Dataset, sql: str):
    """Run ``sql`` and return a pyarrow Table; an SQL mistake is a one-line :class:`QueryError`."""
    con = connect(dataset)
    try:
        return con.sql(sql).to_arrow_table()
    except duckdb.Error as exc:
        views = ", ".join(sorted(r[0] for r in con.execute("SELECT view_name FROM duckdb_views() WHERE NOT internal").fetchall()))
        first = str(exc).strip().splitlines()[0]
        raise QueryError(f"{first} (views: {views or 'none'})") from None


def select_scenes(dataset: Dataset, where: str | None, flag: str = "--scenes") -> dict[str, tuple[str, tuple[str, ...]]]:
    """log → (split, sorted scene tokens) of the scenes matching the SQL ``where`` clause over ``scenes``."""
    if not dataset.has_table("scenes"):
        raise NoDataError(f"{dataset.root}: no scenes table; run `clear-data ingest` first")
    sql = "SELECT log_name, split, scene_token FROM scenes" + (f" WHERE ({where})" if where else "")
    try:
        rows = connect(dataset).execute(sql + " ORDER BY log_name, scene_token").fetchall()
    except duckdb.Error as exc:
        first = str(exc).strip().splitlines()[0]
        raise ConfigError(f"{flag} {where!r} is not a valid WHERE clause over the scenes table: {first}") from None
    out: dict[str, tuple[str, list[str]]] = {}
    for log, split, token in rows:
        out.setdefault(log, (split, []))[1].append(token)
    return {log: (split, tuple(tokens)) for log, (split, tokens) in out.items()}
