"""What the set_a benchmarks share: the conformance set, per-core CPU timing, an ingested copy.

Import this before numpy: it pins BLAS to one thread so that every figure is per core.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

SET_A = Path(__file__).resolve().parents[2].parent / "shared" / "conformance" / "set_a"


def cpu_ms(fn, repeats: int) -> tuple[float, float, object]:
    """(best, median) CPU milliseconds of ``fn()`` over ``repeats`` calls, and its last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.process_time()
        out = fn()
        times.append(1e3 * (time.process_time() - t))
    return min(times), float(np.median(times)), out


def ingest_set_a(work: Path):
    """set_a's logs and maps ingested under ``work``: the :class:`Dataset` the benchmarks read."""
    from clear_data.tables import Dataset
    from pipelines.ingest import IngestConfig, run

    run(IngestConfig(SET_A / "navsim_logs", SET_A / "maps", work, progress=False))
    return Dataset(work)
