"""Declared tables: schemas from ``schemas/``, staged shards committed with markers, manifest, SQL views."""

from clear_data.tables.dataset import Dataset, ShardWriter
from clear_data.tables.files import atomic_write_bytes, digest_json, sha256_file, write_json, write_parquet
from clear_data.tables.markers import Marker, ShardFile
from clear_data.tables.schema import TableSchema, all_tables, load_schema

__all__ = ["Dataset", "Marker", "ShardFile", "ShardWriter", "TableSchema", "all_tables", "atomic_write_bytes", "digest_json",
           "load_schema", "sha256_file", "write_json", "write_parquet"]
