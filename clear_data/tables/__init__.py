"""Declared tables: schemas from ``schemas/``, atomic parquet shards, manifest, SQL views."""

from clear_data.tables.io import (
    Dataset,
    ShardFile,
    atomic_write_bytes,
    sha256_file,
    write_parquet,
)
from clear_data.tables.schema import TableSchema, all_tables, load_schema

__all__ = ["Dataset", "ShardFile", "TableSchema", "all_tables", "atomic_write_bytes", "load_schema", "sha256_file", "write_parquet"]
