"""Declared Arrow schemas: parsed from ``schemas/<table>.toml``, enforced on every write and read.

A schema file names the table, its version, hive partition columns and one ``[[field]]`` per
column with ``type`` (``string``, ``float64``, ``list<list<float64>>`` …), optional ``shape``
(checked on write), ``unit``, ``nullable`` and ``doc``. Units and docs travel into the Arrow
field metadata so ``clear-data info`` and any parquet reader can show them.
"""

from __future__ import annotations

import functools
import re
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from clear_data.errors import SchemaError, ShapeError

_PRIMITIVES = {
    "string": pa.string(),
    "bool": pa.bool_(),
    "int8": pa.int8(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float16": pa.float16(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "binary": pa.binary(),
}
_LIST = re.compile(r"^list<(.+)>$")


def parse_type(text: str) -> pa.DataType:
    text = text.strip()
    if text in _PRIMITIVES:
        return _PRIMITIVES[text]
    match = _LIST.match(text)
    if match:
        return pa.list_(parse_type(match.group(1)))
    raise ValueError(f"unknown schema type {text!r}")


@dataclass(frozen=True)
class FieldSpec:
    name: str
    type: pa.DataType
    nullable: bool = False
    shape: tuple[int | None, ...] | None = None  # list dims, None = any length
    unit: str = ""
    doc: str = ""

    def arrow(self) -> pa.Field:
        meta = {"unit": self.unit, "doc": self.doc}
        if self.shape is not None:
            meta["shape"] = ",".join("*" if d is None else str(d) for d in self.shape)
        return pa.field(self.name, self.type, nullable=self.nullable, metadata=meta)


@dataclass(frozen=True)
class TableSchema:
    """One table's declared layout. ``file_schema`` is what a shard holds (partition columns live in paths)."""

    table: str
    version: int
    doc: str
    fields: tuple[FieldSpec, ...]
    partition_by: tuple[str, ...] = ()
    key: tuple[str, ...] = ()

    @functools.cached_property
    def arrow(self) -> pa.Schema:
        return pa.schema([f.arrow() for f in self.fields], metadata=self._metadata())

    @functools.cached_property
    def file_schema(self) -> pa.Schema:
        keep = [f.arrow() for f in self.fields if f.name not in self.partition_by]
        return pa.schema(keep, metadata=self._metadata())

    def _metadata(self) -> dict[str, str]:
        return {"clear_data.table": self.table, "clear_data.schema_version": str(self.version)}

    def field(self, name: str) -> FieldSpec:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    # -- validation -------------------------------------------------------------------------
    def conform(self, table: pa.Table, where: str, *, partitioned: bool = False) -> pa.Table:
        """Check names, types, nulls and shapes; return the table with declared metadata.

        ``partitioned`` means the partition columns are absent (a single shard on disk).
        """
        target = self.file_schema if partitioned else self.arrow
        if table.schema.names != target.names:
            missing = [n for n in target.names if n not in table.schema.names]
            extra = [n for n in table.schema.names if n not in target.names]
            raise SchemaError(
                f"{where}: table {self.table!r} v{self.version} columns differ from schemas/{self.table}.toml"
                f" (missing {missing}, unexpected {extra}, got order {table.schema.names})"
            )
        for spec_field, column in zip(target, table.columns):
            if not column.type.equals(spec_field.type):
                raise SchemaError(
                    f"{where}: {self.table}.{spec_field.name} has type {column.type}, declared {spec_field.type}"
                )
            if not spec_field.nullable and column.null_count:
                raise SchemaError(f"{where}: {self.table}.{spec_field.name} holds {column.null_count} nulls")
        return table.replace_schema_metadata(None).cast(target)

    def check_shapes(self, table: pa.Table, where: str) -> None:
        """Shapes declared in the schema hold for every row (on write; cheap: offsets only)."""
        for spec in self.fields:
            if spec.shape is None or spec.name not in table.column_names:
                continue
            column = table.column(spec.name).combine_chunks()
            _check_list_shape(column, spec.shape, f"{where}: {self.table}.{spec.name}", table)

    def check_read(self, schema: pa.Schema, where: str, *, partitioned: bool) -> None:
        target = self.file_schema if partitioned else self.arrow
        got = schema.remove_metadata()
        if not got.equals(target.remove_metadata()):
            raise SchemaError(
                f"{where}: on-disk schema of {self.table!r} drifted from schemas/{self.table}.toml:\n"
                f"  on disk:  {got}\n  declared: {target.remove_metadata()}"
            )
        meta = schema.metadata or {}
        version = meta.get(b"clear_data.schema_version", b"").decode()
        if version != str(self.version):
            raise SchemaError(f"{where}: {self.table!r} schema version {version or 'missing'}, code expects {self.version}")


def _check_list_shape(column: pa.Array, shape: tuple[int | None, ...], where: str, table: pa.Table) -> None:
    level = column
    for depth, expected in enumerate(shape):
        if level.null_count:
            raise ShapeError(f"{where}: null list at depth {depth}")
        lengths = pc.list_value_length(level).to_numpy(zero_copy_only=False)
        if expected is not None and len(lengths) and (lengths != expected).any():
            bad = int(np.flatnonzero(lengths != expected)[0])
            raise ShapeError(f"{where}: expected length {expected} at depth {depth}, got {lengths[bad]}" + _row_hint(table, bad, depth))
        level = level.flatten()


def _row_hint(table: pa.Table, index: int, depth: int) -> str:
    if depth or "scene_token" not in table.column_names:
        return ""
    return f" (scene {table.column('scene_token')[index].as_py()})"


def _parse(text: str, source: str) -> TableSchema:
    raw = tomllib.loads(text)
    fields = []
    for f in raw.get("field", []):
        shape = f.get("shape")
        fields.append(
            FieldSpec(
                name=f["name"],
                type=parse_type(f["type"]),
                nullable=bool(f.get("nullable", False)),
                shape=None if shape is None else tuple(None if d in ("*", -1) else int(d) for d in shape),
                unit=f.get("unit", ""),
                doc=f.get("doc", ""),
            )
        )
    if not fields:
        raise SchemaError(f"{source}: no fields declared")
    return TableSchema(
        table=raw["table"],
        version=int(raw["version"]),
        doc=raw.get("doc", ""),
        fields=tuple(fields),
        partition_by=tuple(raw.get("partition_by", ())),
        key=tuple(raw.get("key", ())),
    )


@functools.cache
def load_schema(table: str) -> TableSchema:
    path = resources.files("schemas").joinpath(f"{table}.toml")
    if not path.is_file():
        raise SchemaError(f"no schema declared for table {table!r} (expected schemas/{table}.toml)")
    schema = _parse(path.read_text(), f"schemas/{table}.toml")
    if schema.table != table:
        raise SchemaError(f"schemas/{table}.toml declares table {schema.table!r}")
    return schema


def all_tables() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("schemas").iterdir() if p.name.endswith(".toml"))
