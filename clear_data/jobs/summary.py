"""What a job did, shard by shard, and the short report it prints."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence


@dataclass
class ShardResult:
    shard: str
    status: str  # "done" | "skipped" | "failed"
    rows: dict[str, int] = field(default_factory=dict)  # table → rows written
    error: str | None = None
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)  # stage-specific figures (scenes, cpu_s, max_rss_mb, …)


@dataclass
class JobSummary:
    stage: str
    results: list[ShardResult]
    seconds: float
    pending: list[str] = field(default_factory=list)  # shards not run (the job was interrupted)

    @property
    def failed(self) -> list[ShardResult]:
        return [r for r in self.results if r.status == "failed"]

    @property
    def done(self) -> list[ShardResult]:
        return [r for r in self.results if r.status == "done"]

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    def rows(self, table: str) -> int:
        return sum(r.rows.get(table, 0) for r in self.results)

    def total(self, key: str) -> float:
        """Sum of ``extra[key]`` over the shards done in this run."""
        return sum(r.extra.get(key, 0) for r in self.done)

    def render(self, tables: Sequence[str] = ()) -> str:
        parts = [f"{self.count('done')} written", f"{self.count('skipped')} already complete", f"{len(self.failed)} failed"]
        if self.pending:
            parts.append(f"{len(self.pending)} not started")
        lines = [f"{self.stage}: {len(self.results) + len(self.pending)} shards in {self.seconds:.1f} s — " + ", ".join(parts)]
        if self.count("done"):
            lines += [f"  {table}: {self.rows(table)} rows written" for table in tables if self.rows(table)]
        lines += [f"  FAILED {r.shard}: {r.error}" for r in self.failed]
        return "\n".join(lines)
