"""A dataset directory: hive-partitioned parquet shards, staged, committed with a marker, read back validated.

Layout (the on-disk format; change it only with a schema version bump)::

    DATASET/<table>/<key>=<value>/<shard>.parquet   committed shards: what every reader sees
    DATASET/_markers/<stage>/<shard>.json           completion marker (files, inputs; ``markers``)
    DATASET/_staging/<stage>/<shard>/…              files of a shard being written (never read)
    DATASET/manifest.json                           summary: stages, tables, rows, hashes, code version

A shard's files are written into ``_staging`` and moved into place only when the stage commits
the shard, just before its marker: ``pl.scan_parquet("DATASET/<table>/**/*.parquet")``, duckdb
and pyarrow on the documented paths see complete shards only. A job killed at any moment leaves
at most a staging folder, which the next attempt at that shard clears. Readers here also ignore
files no valid marker lists (a kill between the move and the marker).

What is checked, and when: every read checks that each file a marker lists is in place with the
size it recorded (a ``stat``, no read). The sha256 it recorded is checked where a job relies on
the bytes: when a stage decides whether its shard is current (a changed file makes the shard
stale, so the rerun redoes it) and when a job takes a shard as its input (``upstream``: refused,
naming the stage to rerun), and by :meth:`Dataset.verify` (``clear-data info --verify``). Each
file is hashed once per process while its (inode, size, mtime, ctime) stay the same.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from clear_data.errors import NoDataError, SchemaError
from clear_data.tables.files import sha256_file, write_json, write_parquet
from clear_data.tables.markers import MARKERS_DIR, Marker, ShardFile, marker_path, read_marker, upstream_key
from clear_data.tables.schema import TableSchema, load_schema

MANIFEST = "manifest.json"
STAGING_DIR = "_staging"
SHARD_SUFFIX = ".parquet"

_HASHED: dict[tuple, str] = {}  # (path, device, inode, size, mtime_ns, ctime_ns) → sha256: a file is hashed once per process


def _sha256_once(path: Path, st: os.stat_result) -> str:
    key = (str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    if key not in _HASHED:
        _HASHED[key] = sha256_file(path)
    return _HASHED[key]


def read_validated(path: Path, schema: TableSchema, *, partitioned: bool, columns: list[str] | None = None) -> pa.Table:
    schema.check_read(pq.read_schema(path), str(path), partitioned=partitioned)
    return pq.read_table(path, columns=columns)


@dataclass(frozen=True)
class Dataset:
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # -- paths ------------------------------------------------------------------------------
    def relative_path(self, table: str, name: str, partition: dict[str, str] | None = None) -> Path:
        """``<table>/<key>=<value>/<name>.parquet`` for the partition columns the schema declares."""
        schema = load_schema(table)
        partition = partition or {}
        if set(partition) != set(schema.partition_by):
            raise SchemaError(f"table {table!r} is partitioned by {schema.partition_by}, got {sorted(partition)}")
        return Path(table, *[f"{key}={partition[key]}" for key in schema.partition_by], name + SHARD_SUFFIX)

    def shard_path(self, table: str, shard: str, partition: dict[str, str] | None = None) -> Path:
        return self.root / self.relative_path(table, shard, partition)

    # -- writing ----------------------------------------------------------------------------
    def begin(self, stage: str, shard: str) -> "ShardWriter":
        """Start (or restart) writing a shard: whatever an interrupted attempt staged is cleared."""
        return ShardWriter(self, stage, shard)

    # -- markers ----------------------------------------------------------------------------
    def marker(self, stage: str, shard: str, verify: bool = False) -> Marker | None:
        """The shard's marker if every file it lists is in place with its size (and, with ``verify``, its
        sha256), else None."""
        marker = read_marker(marker_path(self.root, stage, shard))
        return marker if marker is not None and not self.altered(marker, verify) else None

    def markers(self, stage: str | None = None) -> list[Marker]:
        """Every marker on disk (of ``stage``), valid or not, in (stage, shard) order."""
        folder = self.root / MARKERS_DIR
        pattern = f"{stage}/*.json" if stage else "*/*.json"
        found = (read_marker(p) for p in sorted(folder.glob(pattern))) if folder.is_dir() else ()
        return [m for m in found if m is not None]

    def is_current(self, stage: str, shard: str, inputs: dict[str, str]) -> bool:
        """The shard is complete, its files hold the bytes its marker recorded (sha256) and it was built
        from exactly ``inputs``: what a rerun may skip."""
        marker = read_marker(marker_path(self.root, stage, shard))
        return marker is not None and marker.inputs == inputs and not self.altered(marker, verify=True)

    def upstream(self, stage: str, shard: str, command: str) -> dict[str, str]:
        """The input entry for an upstream shard: ``{"<stage>/<shard>": digest}``, or a named error naming
        the command that builds it (the shard is missing, or its files no longer hold the bytes it recorded)."""
        marker = read_marker(marker_path(self.root, stage, shard))
        if marker is None:
            raise NoDataError(f"{self.root}: {stage} shard {shard!r} is not complete; run `{command}` first")
        altered = self.altered(marker, verify=True)
        if altered:
            raise NoDataError(f"{self.root}: {stage} shard {shard!r} changed on disk after it was committed "
                              f"({altered[0]}); rerun `{command}` to rebuild it")
        return {marker.key: marker.digest}

    def retract(self, stage: str, shard: str) -> list[str]:
        """Remove a shard (files, marker) and, recursively, every shard built from it.  → removed keys"""
        return self._remove([upstream_key(stage, shard)])

    def retract_stale_dependents(self, marker: Marker) -> list[str]:
        """Remove (recursively) every shard that recorded ``marker``'s shard with another digest.  → removed keys"""
        stale = [m.key for m in self.markers() if m.inputs.get(marker.key, marker.digest) != marker.digest]
        return self._remove(stale)

    def _remove(self, keys: list[str]) -> list[str]:
        removed, todo = [], list(keys)
        everything = self.markers()
        while todo:
            key = todo.pop()
            if key in removed:
                continue
            st, sh = key.split("/", 1)
            marker = read_marker(marker_path(self.root, st, sh))
            marker_path(self.root, st, sh).unlink(missing_ok=True)
            for f in marker.files if marker else ():
                (self.root / f.path).unlink(missing_ok=True)
            removed.append(key)
            todo += [m.key for m in everything if key in m.inputs]
        return removed

    def valid_markers(self, markers: list[Marker] | None = None) -> list[Marker]:
        """Markers whose files are intact and whose upstream shards are the ones they were built from."""
        raw = self.markers() if markers is None else markers
        intact = {m.key: m for m in raw if self._intact(m)}
        valid: dict[str, Marker] = {}

        def ok(key: str, seen: frozenset = frozenset()) -> bool:
            if key in valid:
                return True
            m = intact.get(key)
            if m is None or key in seen:
                return False
            for up_stage, up_shard in m.upstream():
                up = upstream_key(up_stage, up_shard)
                if not ok(up, seen | {key}) or intact[up].digest != m.inputs[up]:
                    return False
            valid[key] = m
            return True

        return [m for m in raw if ok(m.key)]

    def altered(self, marker: Marker, verify: bool = False) -> list[str]:
        """What differs between the marker's files and the disk: missing, size and, with ``verify``,
        sha256 (one line per file; empty when the shard is intact)."""
        out = []
        for f in marker.files:
            target = self.root / f.path
            try:
                st = target.stat()
            except FileNotFoundError:
                out.append(f"{f.path}: missing")
                continue
            if st.st_size != f.bytes:
                out.append(f"{f.path}: {st.st_size} bytes, committed {f.bytes}")
            elif verify and _sha256_once(target, st) != f.sha256:
                out.append(f"{f.path}: sha256 differs from the committed one (same size)")
        return out

    def _intact(self, marker: Marker) -> bool:
        return not self.altered(marker)

    def verify(self) -> dict[str, list[str]]:
        """Every marker's files hashed against the sha256 it recorded: ``"<stage>/<shard>"`` → what differs
        (only shards with a difference)."""
        return {m.key: altered for m in self.markers() if (altered := self.altered(m, verify=True))}

    # -- reading ----------------------------------------------------------------------------
    def committed(self) -> dict[str, list[Path]]:
        """Table → its committed files that a valid marker lists, in path order (one pass over the markers).

        A file that a marker lists but that changed on disk afterwards (size) is refused loudly:
        silently leaving a shard out would hand a reader part of a table.
        """
        markers = self.markers()
        for m in markers:
            for f in m.files:
                target = self.root / f.path
                if not target.is_file() or target.stat().st_size != f.bytes:
                    got = f"{target.stat().st_size} bytes" if target.is_file() else "missing"
                    raise SchemaError(f"{target}: changed on disk after stage {m.stage!r} committed it ({got}, committed "
                                      f"{f.bytes} bytes); rerun that stage to rebuild shard {m.shard!r}")
        out: dict[str, list[Path]] = {}
        for m in self.valid_markers(markers):
            for f in m.files:
                out.setdefault(f.table, []).append(self.root / f.path)
        return {table: sorted(paths) for table, paths in sorted(out.items())}

    def files(self, table: str) -> list[Path]:
        """Committed files of ``table`` (see :meth:`committed`)."""
        return self.committed().get(table, [])

    def has_table(self, table: str) -> bool:
        return bool(self.files(table))

    def present_tables(self) -> list[str]:
        return list(self.committed())

    def checked_files(self, table: str, files: list[Path] | None = None) -> list[Path]:
        """The committed files of ``table``, each shard's footer checked against the declared schema."""
        schema = load_schema(table)
        files = self.files(table) if files is None else files
        if not files:
            raise NoDataError(f"{self.root}: table {table!r} has no complete shards (run the stage that writes it)")
        for path in files:
            schema.check_read(pq.read_schema(path), str(path), partitioned=True)
        return files

    def scan(self, table: str):
        """A ``pyarrow.dataset.Dataset`` over every committed shard of ``table`` (footers checked)."""
        import pyarrow.dataset as ds  # ~0.5 s to import: only for readers that scan

        schema = load_schema(table)
        files = self.checked_files(table)
        partitioning = None
        if schema.partition_by:
            part_schema = pa.schema([schema.arrow.field(k) for k in schema.partition_by])
            partitioning = ds.partitioning(part_schema, flavor="hive")
        return ds.dataset([str(p) for p in files], schema=schema.arrow, format="parquet", partitioning=partitioning,
                          partition_base_dir=str(self.root / table))

    def read(self, table: str, columns: list[str] | None = None, filter=None) -> pa.Table:
        return self.scan(table).to_table(columns=columns, filter=filter)

    def read_shard(self, table: str, shard: str, partition: dict[str, str] | None = None, columns=None) -> pa.Table:
        return read_validated(self.shard_path(table, shard, partition), load_schema(table), partitioned=True, columns=columns)

    def incomplete(self) -> dict[str, list[str]]:
        """Stage → shards that are staged but not committed, or whose marker is no longer valid."""
        out: dict[str, list[str]] = {}
        staging = self.root / STAGING_DIR
        for folder in sorted(staging.glob("*/*")) if staging.is_dir() else ():
            out.setdefault(folder.parent.name, []).append(folder.name)
        markers = self.markers()
        valid = {m.key for m in self.valid_markers(markers)}
        for m in markers:
            if m.key not in valid:
                out.setdefault(m.stage, []).append(m.shard)
        return {k: sorted(set(v)) for k, v in sorted(out.items())}

    # -- manifest ---------------------------------------------------------------------------
    def manifest(self) -> dict:
        path = self.root / MANIFEST
        return json.loads(path.read_text()) if path.is_file() else {}

    def update_manifest(self, stage: str, record: dict) -> dict:
        """Record a stage's inputs/config; the tables (rows, files, hashes) come from the valid markers."""
        from clear_data import __version__

        manifest = self.manifest()
        manifest["code_version"] = __version__
        manifest.setdefault("stages", {})[stage] = record
        tables: dict[str, dict] = {}
        for m in self.valid_markers():
            for f in m.files:
                entry = tables.setdefault(f.table, {"schema_version": load_schema(f.table).version, "rows": 0, "files": {}})
                entry["rows"] += f.rows
                entry["files"][f.path] = {"rows": f.rows, "sha256": f.sha256}
        manifest["tables"] = {k: {**v, "files": dict(sorted(v["files"].items()))} for k, v in sorted(tables.items())}
        write_json(self.root / MANIFEST, manifest)
        return manifest


class ShardWriter:
    """Writes one shard's files into its staging folder; ``commit`` moves them into place with the marker."""

    def __init__(self, dataset: Dataset, stage: str, shard: str):
        self.dataset, self.stage, self.shard = dataset, stage, shard
        self.staging = dataset.root / STAGING_DIR / stage / shard
        shutil.rmtree(self.staging, ignore_errors=True)
        self.files: list[ShardFile] = []

    def write(self, table: str, data: pa.Table, partition: dict[str, str] | None = None, name: str | None = None) -> ShardFile:
        """Validate ``data`` (without partition columns) against its schema and stage it; ``name``
        defaults to the shard (a shard may write several files of one table: pass distinct names)."""
        schema = load_schema(table)
        relative = self.dataset.relative_path(table, name or self.shard, partition)
        where = str(self.dataset.root / relative)
        schema.check_shapes(data, where)
        data = schema.conform(data, where, partitioned=True)
        staged = self.staging / relative
        write_parquet(data, staged)
        record = ShardFile(table, str(relative), data.num_rows, staged.stat().st_size, sha256_file(staged))
        self.files.append(record)
        return record

    def commit(self, inputs: dict[str, str], extra: dict | None = None) -> Marker:
        """Move the staged files into place and write the marker; every shard built from another
        version of this one is retracted (it will be rebuilt from this one by its own stage)."""
        root = self.dataset.root
        path = marker_path(root, self.stage, self.shard)
        old = read_marker(path)
        path.unlink(missing_ok=True)  # from here until the new marker, the shard is incomplete
        new = Marker(self.stage, self.shard, tuple(self.files), dict(inputs), dict(extra or {}))
        keep = {f.path for f in new.files}
        for f in old.files if old else ():
            if f.path not in keep:
                (root / f.path).unlink(missing_ok=True)
        for f in new.files:
            (root / f.path).parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.staging / f.path, root / f.path)
        write_json(path, new.to_json())
        shutil.rmtree(self.staging, ignore_errors=True)
        self.dataset.retract_stale_dependents(new)
        return new
