"""Cut NAVSIM scenes out of a log exactly as ``navsim.common.dataloader.filter_scenes`` does."""

from __future__ import annotations

from dataclasses import dataclass

from clear_data.errors import ConfigError
from clear_data.navsim.log import LogFrames


@dataclass(frozen=True)
class SceneFilter:
    """``SceneFilter`` of NAVSIM. Defaults = navtrain/navtest without token lists (every frame starts a window)."""

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = 1  # None → h + f, as NAVSIM's default
    has_route: bool = True
    tokens: frozenset[str] | None = None
    log_names: frozenset[str] | None = None

    def __post_init__(self) -> None:
        if self.num_history_frames < 1 or self.num_future_frames < 0:
            raise ConfigError(f"scene filter: need num_history_frames >= 1 and num_future_frames >= 0, "
                              f"got {self.num_history_frames} and {self.num_future_frames}")
        if self.frame_interval is not None and self.frame_interval < 1:
            raise ConfigError(f"--frame-interval must be >= 1, got {self.frame_interval}")

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames


@dataclass(frozen=True)
class SceneWindow:
    start: int  # index of the window's first frame in the log
    current: int  # index of frame h-1; its token is the scene token
    token: str


def cut_scenes(log: LogFrames, scene_filter: SceneFilter) -> list[SceneWindow]:
    """Windows ``frames[i : i + h + f]`` for i = 0, interval, …; truncated and route-less ones dropped.

    A later window with the same token replaces an earlier one (NAVSIM stores them in a dict).
    """
    if scene_filter.log_names is not None and log.log_name not in scene_filter.log_names:
        return []
    n = scene_filter.num_frames
    step = scene_filter.frame_interval or n
    h = scene_filter.num_history_frames
    scenes: dict[str, SceneWindow] = {}
    for start in range(0, log.num_frames, step):
        if start + n > log.num_frames:
            continue
        current = start + h - 1
        if scene_filter.has_route and not log.roadblock_ids[current]:
            continue
        token = str(log.token[current])
        if scene_filter.tokens is not None and token not in scene_filter.tokens:
            continue
        scenes[token] = SceneWindow(start, current, token)
    return list(scenes.values())
