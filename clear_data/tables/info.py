"""Human-readable description of a dataset: tables, declared schemas, row counts, unfinished stages."""

from __future__ import annotations

import pyarrow.parquet as pq

from clear_data.errors import NoDataError
from clear_data.tables.dataset import Dataset
from clear_data.tables.schema import load_schema


def _exists(dataset: Dataset) -> None:
    if not dataset.root.is_dir():
        raise NoDataError(f"{dataset.root}: no such dataset directory")


def verify_report(dataset: Dataset) -> tuple[str, bool]:
    """Every committed file hashed against the sha256 its marker recorded → (report, all match)."""
    _exists(dataset)
    altered = dataset.verify()
    markers = dataset.markers()
    if not altered:
        files = sum(len(m.files) for m in markers)
        return f"verified: {files} files of {len(markers)} shards hold the bytes their markers recorded (sha256)", True
    lines = [f"changed on disk after they were committed: {len(altered)} of {len(markers)} shards "
             "(rerun their stage to rebuild them)"]
    lines += [f"  {key}: {problem}" for key, problems in altered.items() for problem in problems]
    return "\n".join(lines), False


def describe(dataset: Dataset, schemas: bool = True) -> str:
    _exists(dataset)
    manifest = dataset.manifest()
    lines = [f"dataset {dataset.root}  (code {manifest.get('code_version', '?')})"]
    incomplete = dataset.incomplete()
    if incomplete:
        lines.append("incomplete shards (staged, or built from inputs that have changed; rerun their stage):")
        lines += [f"  {stage}: {len(shards)} ({', '.join(shards[:4])}{', …' if len(shards) > 4 else ''})"
                  for stage, shards in incomplete.items()]
    committed = dataset.committed()
    if not committed:
        lines.append("no complete tables yet")
    for table, paths in committed.items():
        schema = load_schema(table)
        files = dataset.checked_files(table, paths)  # raises if any shard drifted from its schema
        rows = sum(pq.read_metadata(p).num_rows for p in files)
        parts = f", partitioned by {', '.join(schema.partition_by)}" if schema.partition_by else ""
        lines.append(f"\n{table}  v{schema.version}: {rows} rows in {len(files)} shards{parts}")
        if schema.doc:
            lines.append(f"  {schema.doc}")
        if not schemas:
            continue
        for f in schema.fields:
            unit = f" [{f.unit}]" if f.unit else ""
            shape = f" shape {tuple('*' if d is None else d for d in f.shape)}" if f.shape else ""
            null = " nullable" if f.nullable else ""
            lines.append(f"  {f.name:<28} {str(f.type):<26}{unit}{shape}{null}  {f.doc}".rstrip())
    return "\n".join(lines)
