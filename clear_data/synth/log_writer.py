"""OpenScene / NAVSIM log pickles: a list of 2 Hz frame dicts with the keys, types and conventions
of ../shared/spec/navsim-logs.md and the conformance logs.

The official devkits run numpy 1.23, which cannot load numpy-2 pickles (they name
``numpy._core``). :class:`CompatPickler` therefore writes every array as a call of
``numpy.array(nested list, dtype)`` (``numpy.zeros(shape, dtype)`` when empty) and numpy scalars as
Python numbers, so a log names only ``numpy.array``, ``numpy.zeros`` and builtins — present in
numpy 1.x and 2.x alike — and loads back bit for bit.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data.navsim.cameras import CAMERAS

CAMERA_YAW_DEG = {"CAM_F0": 0, "CAM_L0": 55, "CAM_L1": 110, "CAM_L2": 150, "CAM_R0": -55, "CAM_R1": -110,
                  "CAM_R2": -150, "CAM_B0": 180}
INTRINSIC = np.array([[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]])
# The lidar frame is the ego (rear-axle) frame: the logs hold ``gt_boxes`` in the ego frame (what the metrics
# read) and NAVSIM's camera overlay reads the same boxes as lidar-frame boxes, so with this identity both
# readings agree and boxes project onto their rendered cuboids. The cameras' mounting lives in sensor2lidar.
LIDAR2EGO = np.zeros(3)
CAMERA_MOUNT = np.array([1.5, 0.0, 1.6])  # m: the camera ring's centre in the ego frame (above the front axle)
PICKLE_PROTOCOL = 4
COMMANDS = {"left": (1, 0, 0, 0), "straight": (0, 1, 0, 0), "right": (0, 0, 1, 0), "unknown": (0, 0, 0, 1)}


class CompatPickler(pickle.Pickler):
    """Arrays → ``numpy.array(list, dtype)``; numpy scalars → Python numbers (see module docstring)."""

    def reducer_override(self, obj):
        if isinstance(obj, np.ndarray):
            if obj.dtype.kind not in "biufU":
                raise pickle.PicklingError(f"log arrays must be numeric or str, got dtype {obj.dtype}")
            if obj.size == 0:
                return np.zeros, (obj.shape, obj.dtype.str)
            return np.array, (obj.tolist(), obj.dtype.str)
        if isinstance(obj, np.generic):
            value = obj.item()
            return type(value), (value,)
        return NotImplemented


def dumps(obj) -> bytes:
    buf = io.BytesIO()
    CompatPickler(buf, protocol=PICKLE_PROTOCOL).dump(obj)
    return buf.getvalue()


def _camera(name: str, log_name: str, token: str) -> dict:
    """Camera axes (x right, y down, z forward) in the lidar frame (x forward, y left, z up)."""
    yaw = np.deg2rad(CAMERA_YAW_DEG[name])
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    rotation = np.column_stack([right, [0.0, 0.0, -1.0], forward])
    return {
        "data_path": f"{log_name}/{name}/{token}.jpg",
        "sensor2lidar_rotation": np.round(rotation, 12),
        "sensor2lidar_translation": CAMERA_MOUNT + np.array([0.4 * np.cos(yaw), 0.4 * np.sin(yaw), 0.0]),
        "cam_intrinsic": INTRINSIC.copy(),
        "distortion": np.zeros(5),
    }


@dataclass(frozen=True)
class LogContent:
    """Everything one log says, per frame F (global UTM frame unless noted)."""

    log_name: str
    log_token: str
    scene_token: str
    map_location: str
    vehicle_name: str
    tokens: list[str]
    timestamps: np.ndarray  # (F,) int µs
    ego_pose: np.ndarray  # (F, 3) rear axle x, y, heading
    ego_dynamics: np.ndarray  # (F, 4) vx, vy, ax, ay in the ego frame
    yaw_rate: np.ndarray  # (F,)
    commands: list[str]  # COMMANDS keys
    roadblock_ids: list[list[str]]
    traffic_lights: list[list[tuple[int, bool]]]
    boxes: list[np.ndarray]  # per frame (N, 7) ego frame
    names: list[list[str]]
    velocities: list[np.ndarray]  # per frame (N, 3) ego frame
    instance_tokens: list[list[str]]
    track_tokens: list[list[str]]


def build_frames(log: LogContent) -> list[dict]:
    frames = []
    n = len(log.tokens)
    for i, token in enumerate(log.tokens):
        x, y, h = (float(v) for v in log.ego_pose[i])
        quat = np.array([np.cos(h / 2), 0.0, 0.0, np.sin(h / 2)])
        vx, vy, ax, ay = (float(v) for v in log.ego_dynamics[i])
        can_bus = np.zeros(18)
        can_bus[0:3] = (x, y, 0.0)
        can_bus[3:7] = quat
        can_bus[7:9] = (ax, ay)
        can_bus[12] = float(log.yaw_rate[i])
        can_bus[13:15] = (vx, vy)
        frames.append({
            "token": token,
            "frame_idx": i,
            "timestamp": int(log.timestamps[i]),
            "log_name": log.log_name,
            "log_token": log.log_token,
            "scene_name": f"{log.log_name}-scene",
            "scene_token": log.scene_token,
            "map_location": log.map_location,
            "vehicle_name": log.vehicle_name,
            "roadblock_ids": list(log.roadblock_ids[i]),
            "traffic_lights": [(int(c), bool(r)) for c, r in log.traffic_lights[i]],
            "ego2global_translation": np.array([x, y, 0.0]),
            "ego2global_rotation": quat,
            "ego_dynamic_state": [vx, vy, ax, ay],
            "driving_command": np.array(COMMANDS[log.commands[i]], dtype=np.int64),
            "can_bus": can_bus,
            "lidar_path": f"{log.log_name}/MergedPointCloud/{token}.pcd",
            "lidar2ego_translation": LIDAR2EGO.copy(),
            "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
            "cams": {name: _camera(name, log.log_name, token) for name in CAMERAS},
            "sample_prev": log.tokens[i - 1] if i > 0 else None,
            "sample_next": log.tokens[i + 1] if i + 1 < n else None,
            "anns": {
                "gt_boxes": np.asarray(log.boxes[i], dtype=np.float64).reshape(-1, 7),
                "gt_names": np.array(log.names[i], dtype=str) if log.names[i] else np.zeros(0, dtype="<U1"),
                "gt_velocity_3d": np.asarray(log.velocities[i], dtype=np.float64).reshape(-1, 3),
                "instance_tokens": list(log.instance_tokens[i]),
                "track_tokens": list(log.track_tokens[i]),
            },
        })
    return frames


def write_log(path: Path, frames: list[dict]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(dumps(frames))
    return path
