"""Named errors. Each carries enough context (file, scene, field) to act on without a debugger."""

from __future__ import annotations


class ClearDataError(Exception):
    """Base class of every error this toolkit raises on purpose."""


class SchemaError(ClearDataError):
    """A table does not match its declared schema in ``schemas/``."""


class ShapeError(ClearDataError):
    """An array field has the wrong shape or holds non-finite values."""


class LogFormatError(ClearDataError):
    """A NAVSIM log pickle is unreadable or a frame breaks the format (names file, frame, field)."""

    def __init__(self, path: str, message: str, frame_token: str | None = None, field: str | None = None):
        self.path, self.frame_token, self.field = str(path), frame_token, field
        where = self.path
        if frame_token is not None:
            where += f", frame {frame_token}"
        if field is not None:
            where += f", field {field!r}"
        super().__init__(f"{where}: {message}")


class MapError(ClearDataError):
    """A map location is missing or its GeoPackage breaks the nuPlan layout."""


class NoDataError(ClearDataError):
    """A stage found nothing to work on (zero logs, zero scenes)."""


class CandidateError(ClearDataError):
    """Candidate trajectories handed to the scorer are malformed; lists the offending rows."""

    def __init__(self, message: str, rows: list[str]):
        self.rows = rows
        shown = "; ".join(rows[:5]) + ("; …" if len(rows) > 5 else "")
        super().__init__(f"{message} ({len(rows)}: {shown})")


class SceneError(ClearDataError):
    """A scene cannot be processed by a stage (e.g. its route is not on the map)."""

    def __init__(self, scene_token: str, message: str):
        self.scene_token = scene_token
        super().__init__(f"scene {scene_token}: {message}")


class ConfigError(ClearDataError):
    """A configuration value or mode argument is invalid (names the field and the bad value)."""


class QueryError(ClearDataError):
    """An SQL query over a dataset is not valid (names the first line of duckdb's message and the views)."""


class JobInterrupted(BaseException):
    """SIGINT / SIGTERM stopped a job; ``summary`` holds the shards that completed before it.

    Not a ClearDataError (nothing was wrong with the input) and, like KeyboardInterrupt, not an
    Exception, so no ``except Exception`` can swallow it.
    """

    def __init__(self, signum: int, summary=None):
        import signal

        self.signum = signum
        self.summary = summary
        super().__init__(f"interrupted by {signal.Signals(signum).name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # 130 for SIGINT, 143 for SIGTERM, as a shell reports them


class SubmissionError(ClearDataError):
    """A submission that cannot be scored: names the file, the scene and the field (one line)."""

    def __init__(self, path, message: str, scene: str | None = None, field: str | None = None, more: int = 0):
        self.path, self.scene, self.field = str(path), scene, field
        where = self.path
        if scene is not None:
            where += f": scene {scene}"
        if field is not None:
            where += f", field {field!r}"
        tail = f" (and {more} more like it)" if more else ""
        super().__init__(f"{where}: {message}{tail}")
