"""Atomic file writes that respect the umask, and content hashes.

Every file the toolkit writes goes through a temporary name in the same folder and one
``os.replace``: a reader sees the old file or the new one, never half of one. Temporary files
are created like ``open()`` creates files (mode 0666 minus the umask), so a group can share a
dataset; ``tempfile.mkstemp`` would make every file 0600.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

# Fixed writer settings: the same rows give the same bytes.
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, row_group_size=64 * 1024, write_statistics=True)


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def current_umask() -> int:
    """The process umask, read without changing it (Linux: /proc/self/status; else set-and-restore)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def follow_umask(path: Path) -> None:
    """Give ``path`` (a file, or every file under a folder) the mode ``open()`` would have: 0666 minus the
    umask. For files other libraries create 0600 (safetensors' weight files, transformers' exports)."""
    path = Path(path)
    mode = 0o666 & ~current_umask()
    for file in ([path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]):
        os.chmod(file, mode)


def digest_json(value) -> str:
    """sha256 of the canonical JSON of ``value`` (sorted keys): a fingerprint of configs and input sets."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


def _temp_name(path: Path) -> Path:
    return path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for open()
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, value) -> None:
    atomic_write_bytes(path, (json.dumps(value, sort_keys=True, indent=1) + "\n").encode())


def write_parquet(table: pa.Table, path: Path) -> None:
    """``table`` to ``path`` through a temporary file and a rename, with the fixed writer settings."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        pq.write_table(table, tmp, **PARQUET_OPTIONS)  # pyarrow opens the file as open() does: umask applies
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
