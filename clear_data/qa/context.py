"""What the QA stage reads per scene: the ego, its objects and lights at the current frame, its
route and expert future — plus the map facts the answers need (lane connectors and junctions).

This module is the I/O edge of ``clear_data.qa``: it turns one log's ingest tables and one map
location's tables into plain arrays. Everything downstream (facts, prompt, templates) is pure.
The current frame of a scene is the frame whose token is the scene token (NAVSIM's convention).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow.dataset as ds

from clear_data.errors import SchemaError
from clear_data.geometry import wrap
from clear_data.maps.api import LANE_CONNECTOR, ROADBLOCK_CONNECTOR, MapApi, build_map_api
from clear_data.tables import Dataset
from clear_data.tables.codecs import list_array_to_numpy, object_array


@dataclass(frozen=True, eq=False)
class SceneObservation:
    """One scene as the QA stage sees it. Frames are the current rear-axle frame unless named global."""

    token: str
    log_name: str
    split: str
    map_location: str
    ego_pose: np.ndarray  # (3,) global x, y, heading of the rear axle
    ego_velocity: np.ndarray  # (2,) m/s, ego frame
    ego_acceleration: np.ndarray  # (2,) m/s^2, ego frame
    history: np.ndarray  # (H, 3) past poses relative to the current one (last row zero)
    driving_command: np.ndarray  # (4,) one-hot: left, straight, right, unknown
    future: np.ndarray  # (8, 3) expert future, t = 0.5 … 4 s
    maneuver: str  # maneuver class of ``future`` (scenes.maneuver)
    route: tuple[str, ...]  # roadblock / roadblock-connector ids in driving order
    agent_category: np.ndarray  # (A,) str, the current frame's boxes
    agent_track: np.ndarray  # (A,) str
    agent_box: np.ndarray  # (A, 7) x, y, z, length, width, height, yaw (ego frame)
    agent_velocity: np.ndarray  # (A, 3) m/s (ego frame)
    lights: dict[str, bool] = field(default_factory=dict)  # lane connector id → is_red, current frame


@dataclass(frozen=True, eq=False)
class QaMap:
    """The map of one location with what the QA answers need about lane connectors and junctions."""

    api: MapApi
    conn_ids: np.ndarray  # (C,) str lane connector ids (NAVSIM's string ids)
    conn_rows: np.ndarray  # (C,) rows in api.lanes
    conn_start: np.ndarray  # (C, 3) global pose where the connector starts (its stop line)
    conn_turn: np.ndarray  # (C,) rad, heading change from start to end (+ = left)
    junction_block: np.ndarray  # (m,) bool over api.blocks rows: a roadblock connector inside an intersection

    def connector(self, lane_row: int) -> int:
        """Index into the conn_* arrays of a lane-graph row (-1 if it is not a connector)."""
        hit = np.flatnonzero(self.conn_rows == lane_row)
        return int(hit[0]) if len(hit) else -1


def _line_pose(line) -> tuple[np.ndarray, float]:
    """Start pose and heading change of a connector's baseline (NaN when it has none)."""
    if line is None:
        return np.full(3, np.nan), np.nan
    xy = np.asarray(line.coords, dtype=np.float64)[:, :2]  # (P, 2)
    d = np.diff(xy, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if not len(d):
        return np.array([xy[0, 0], xy[0, 1], np.nan]), np.nan
    h0, h1 = np.arctan2(d[0, 1], d[0, 0]), np.arctan2(d[-1, 1], d[-1, 0])
    headings = np.arctan2(d[:, 1], d[:, 0])
    turn = float(np.sum(wrap(np.diff(headings)))) if len(headings) > 1 else float(wrap(h1 - h0))
    return np.array([xy[0, 0], xy[0, 1], h0]), turn


def build_qa_map(dataset: Dataset, location: str) -> QaMap:
    """Lane connectors (start pose, turn) and junction flags of one map location."""
    api = build_map_api(dataset, location)
    lanes, blocks = api.lanes, api.blocks
    rows = np.flatnonzero(lanes.kind == LANE_CONNECTOR)  # (C,)
    poses = [_line_pose(lanes.baseline[r]) for r in rows]
    start = np.array([p[0] for p in poses]).reshape(-1, 3)
    turn = np.array([p[1] for p in poses], dtype=np.float64)
    rbc = dataset.read("map_roadblock_connectors", columns=["roadblock_connector_id", "intersection_id"],
                       filter=ds.field("location") == location)
    junction = np.zeros(len(blocks.ids), dtype=bool)
    ids = rbc.column("roadblock_connector_id").to_numpy()
    inside = ~np.asarray(rbc.column("intersection_id").is_null().to_numpy(zero_copy_only=False))
    for block_id in ids[inside]:
        row = blocks.row(int(block_id), ROADBLOCK_CONNECTOR)
        if row >= 0:
            junction[row] = True
    return QaMap(api, object_array([str(v) for v in lanes.ids[rows]]), rows, start, turn, junction)


class QaMaps:
    """The QA maps one task needs, each built once (owned by the task, never global)."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset
        self._maps: dict[str, QaMap] = {}

    def get(self, location: str) -> QaMap:
        if location not in self._maps:
            self._maps[location] = build_qa_map(self.dataset, location)
        return self._maps[location]


def _column(table, name: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    return list_array_to_numpy(table.column(name), shape, f"{where}.{name}")


def log_observations(dataset: Dataset, split: str, log_name: str, tokens: set[str] | None = None) -> list[SceneObservation]:
    """Every scene of one ingested log (or those in ``tokens``), sorted by token."""
    part = {"split": split}
    scenes = dataset.read_shard("scenes", log_name, part)
    agents = dataset.read_shard("agents", log_name, part)
    lights = dataset.read_shard("traffic_lights", log_name, part)
    where = str(dataset.shard_path("scenes", log_name, part))
    tokens_col = scenes.column("scene_token").to_pylist()
    pose = _column(scenes, "ego_pose", (3,), where)
    vel = _column(scenes, "ego_velocity", (2,), where)
    acc = _column(scenes, "ego_acceleration", (2,), where)
    cmd = _column(scenes, "driving_command", (4,), where)
    future = _column(scenes, "future_poses", (8, 3), where)
    a_where = str(dataset.shard_path("agents", log_name, part))
    a_frame = np.asarray(agents.column("frame_token").to_pylist(), dtype=object)
    a_cat = np.asarray(agents.column("category").to_pylist(), dtype=object)
    a_track = np.asarray(agents.column("track_token").to_pylist(), dtype=object)
    a_box = _column(agents, "box", (7,), a_where)
    a_vel = _column(agents, "velocity", (3,), a_where)
    by_frame: dict[str, list[int]] = {}
    for i, frame in enumerate(a_frame):
        by_frame.setdefault(frame, []).append(i)
    light_rows: dict[str, dict[str, bool]] = {}
    for frame, conn, red in zip(lights.column("frame_token").to_pylist(), lights.column("lane_connector_id").to_pylist(),
                                lights.column("is_red").to_pylist()):
        light_rows.setdefault(frame, {})[str(conn)] = bool(red)
    out = []
    order = sorted(range(len(tokens_col)), key=lambda i: tokens_col[i])
    for i in order:
        token = tokens_col[i]
        if tokens is not None and token not in tokens:
            continue
        row = scenes.slice(i, 1).to_pylist()[0]
        history = np.asarray(row["history_poses"], dtype=np.float64).reshape(-1, 3)
        if history.shape[0] < 1:
            raise SchemaError(f"{where}: scene {token}: history_poses is empty")
        sel = np.asarray(by_frame.get(token, []), dtype=np.int64)
        out.append(SceneObservation(
            token=token, log_name=row["log_name"], split=split, map_location=row["map_location"],
            ego_pose=pose[i], ego_velocity=vel[i], ego_acceleration=acc[i], history=history,
            driving_command=cmd[i], future=future[i], maneuver=row["maneuver"], route=tuple(row["roadblock_ids"]),
            agent_category=a_cat[sel], agent_track=a_track[sel], agent_box=a_box[sel].reshape(-1, 7),
            agent_velocity=a_vel[sel].reshape(-1, 3), lights=light_rows.get(token, {})))
    return out


def scene_index(dataset: Dataset) -> dict[str, tuple[str, str]]:
    """scene token → (split, log) of every committed scene: what an imported QA record is matched against."""
    table = dataset.read("scenes", columns=["scene_token", "split", "log_name"])
    return {t: (s, log) for t, s, log in zip(table.column("scene_token").to_pylist(), table.column("split").to_pylist(),
                                            table.column("log_name").to_pylist())}


def camera_index(dataset: Dataset) -> dict[str, list[tuple[str, str]]]:
    """image file name → [(data_path, frame token)] for every camera entry of every frame.

    ReCogDrive's multi-QA files carry no token, only camera paths; a path's tail is the entry's
    ``data_path`` (``<log>/CAM_F0/<name>.jpg``), which names the frame (history frames included:
    its ``cont`` records list the four history frames' front images).
    """
    if not dataset.has_table("cameras"):
        return {}
    table = dataset.read("cameras", columns=["frame_token", "data_path"])
    out: dict[str, list[tuple[str, str]]] = {}
    for frame, path in zip(table.column("frame_token").to_pylist(), table.column("data_path").to_pylist()):
        if path:
            out.setdefault(path.replace("\\", "/").rsplit("/", 1)[-1], []).append((path.replace("\\", "/"), frame))
    return {k: sorted(v) for k, v in out.items()}


def scene_history(dataset: Dataset) -> dict[str, frozenset[str]]:
    """scene token → the tokens of its history frames (the window's first ``num_history_frames``, current included)."""
    table = dataset.read("scenes", columns=["scene_token", "frame_tokens", "num_history_frames"])
    return {t: frozenset(frames[:h]) for t, frames, h in zip(table.column("scene_token").to_pylist(),
                                                              table.column("frame_tokens").to_pylist(),
                                                              table.column("num_history_frames").to_pylist())}
