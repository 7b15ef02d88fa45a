"""Dataset directory: hive-partitioned parquet shards, written atomically and validated both ways.

Layout (constants below are the on-disk format; change them only with a schema version bump)::

    DATASET/manifest.json
    DATASET/<table>/<key>=<value>/<shard>.parquet
    DATASET/_done/<stage>/<shard>.json      completion marker, written after all of a shard's files
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from clear_data.errors import NoDataError, SchemaError
from clear_data.tables.schema import TableSchema, load_schema

MANIFEST = "manifest.json"
DONE_DIR = "_done"
SHARD_SUFFIX = ".parquet"
# Fixed writer settings: the same rows give the same bytes.
_WRITE_OPTIONS = dict(compression="zstd", compression_level=3, row_group_size=64 * 1024, write_statistics=True)


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Temp file + rename. No fsync: completion markers carry hashes, so a torn file is detected."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_parquet(table: pa.Table, path: Path) -> None:
    """Write ``table`` to ``path`` through a temp file + rename: readers never see half a shard."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        pq.write_table(table, tmp, **_WRITE_OPTIONS)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_validated(path: Path, schema: TableSchema, *, partitioned: bool, columns: list[str] | None = None) -> pa.Table:
    schema.check_read(pq.read_schema(path), str(path), partitioned=partitioned)
    return pq.read_table(path, columns=columns)


@dataclass(frozen=True)
class ShardFile:
    table: str
    path: str  # relative to the dataset root
    rows: int
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Dataset:
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # -- writing ----------------------------------------------------------------------------
    def shard_path(self, table: str, shard: str, partition: dict[str, str] | None = None) -> Path:
        schema = load_schema(table)
        partition = partition or {}
        if set(partition) != set(schema.partition_by):
            raise SchemaError(f"table {table!r} is partitioned by {schema.partition_by}, got {sorted(partition)}")
        parts = [f"{key}={partition[key]}" for key in schema.partition_by]
        return self.root.joinpath(table, *parts, shard + SHARD_SUFFIX)

    def write_shard(self, table: str, data: pa.Table, shard: str, partition: dict[str, str] | None = None) -> ShardFile:
        """Validate ``data`` (without partition columns) against its schema and write it atomically."""
        schema = load_schema(table)
        path = self.shard_path(table, shard, partition)
        schema.check_shapes(data, str(path))
        data = schema.conform(data, str(path), partitioned=True)
        write_parquet(data, path)
        return ShardFile(table, str(path.relative_to(self.root)), data.num_rows, path.stat().st_size, sha256_file(path))

    def mark_done(self, stage: str, shard: str, files: Iterable[ShardFile], extra: dict | None = None) -> None:
        record = {"shard": shard, "files": [f.__dict__ for f in files], **(extra or {})}
        atomic_write_bytes(self._done_path(stage, shard), json.dumps(record, sort_keys=True, indent=1).encode())

    def done_record(self, stage: str, shard: str) -> dict | None:
        """The completion record of a shard if every file it lists is there whole, else None.

        Files are renamed into place only once written, so a size check catches a file that was
        replaced or truncated afterwards without rehashing the dataset on every rerun.
        """
        path = self._done_path(stage, shard)
        if not path.is_file():
            return None
        try:
            record = json.loads(path.read_text())
        except json.JSONDecodeError:
            return None
        for f in record["files"]:
            target = self.root / f["path"]
            if not target.is_file() or target.stat().st_size != f.get("bytes"):
                return None
        return record

    def done_shards(self, stage: str) -> list[dict]:
        folder = self.root / DONE_DIR / stage
        if not folder.is_dir():
            return []
        return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]

    def _done_path(self, stage: str, shard: str) -> Path:
        return self.root / DONE_DIR / stage / f"{shard}.json"

    # -- reading ----------------------------------------------------------------------------
    def has_table(self, table: str) -> bool:
        return any((self.root / table).rglob("*" + SHARD_SUFFIX)) if (self.root / table).is_dir() else False

    def files(self, table: str) -> list[Path]:
        return sorted((self.root / table).rglob("*" + SHARD_SUFFIX)) if (self.root / table).is_dir() else []

    def scan(self, table: str) -> ds.Dataset:
        """A pyarrow dataset over every shard of ``table``; each shard's footer is checked first."""
        schema = load_schema(table)
        files = self.files(table)
        if not files:
            raise NoDataError(f"{self.root}: table {table!r} has no shards (run the stage that writes it)")
        for path in files:
            schema.check_read(pq.read_schema(path), str(path), partitioned=True)
        partitioning = None
        if schema.partition_by:
            part_schema = pa.schema([schema.arrow.field(k) for k in schema.partition_by])
            partitioning = ds.partitioning(part_schema, flavor="hive")
        return ds.dataset(
            [str(p) for p in files],
            schema=schema.arrow,
            format="parquet",
            partitioning=partitioning,
            partition_base_dir=str(self.root / table),
        )

    def read(self, table: str, columns: list[str] | None = None, filter=None) -> pa.Table:
        return self.scan(table).to_table(columns=columns, filter=filter)

    def read_shard(self, table: str, shard: str, partition: dict[str, str] | None = None, columns=None) -> pa.Table:
        return read_validated(self.shard_path(table, shard, partition), load_schema(table), partitioned=True, columns=columns)

    def present_tables(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("_") and self.files(p.name))

    # -- manifest ---------------------------------------------------------------------------
    def manifest(self) -> dict:
        path = self.root / MANIFEST
        return json.loads(path.read_text()) if path.is_file() else {}

    def update_manifest(self, stage: str, record: dict) -> dict:
        """Record a stage's inputs/config; row counts and hashes of every table come from the shard records."""
        from clear_data import __version__

        manifest = self.manifest()
        manifest["code_version"] = __version__
        manifest.setdefault("stages", {})[stage] = record
        tables: dict[str, dict] = {}
        folder = self.root / DONE_DIR
        for done in sorted(folder.glob("*/*.json")) if folder.is_dir() else []:
            for f in json.loads(done.read_text())["files"]:
                entry = tables.setdefault(f["table"], {"schema_version": load_schema(f["table"]).version, "rows": 0, "files": {}})
                entry["rows"] += f["rows"]
                entry["files"][f["path"]] = {"rows": f["rows"], "sha256": f["sha256"]}
        manifest["tables"] = dict(sorted(tables.items()))
        atomic_write_bytes(self.root / MANIFEST, json.dumps(manifest, sort_keys=True, indent=1).encode())
        return manifest
