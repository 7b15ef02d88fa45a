"""Read one OpenScene/NAVSIM log pickle into checked struct-of-arrays records.

Only the keys NAVSIM v1.1/v2 read are used (../shared/spec/navsim-logs.md §2). The unpickler
accepts builtins and numpy only, so a log cannot run code; anything else is a format error.
"""

from __future__ import annotations

import io
import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clear_data.errors import LogFormatError
from clear_data.geometry import rotate, wrap, yaw_from_quaternion
from clear_data.navsim.cameras import CameraEntries, read_cameras

MAP_LOCATIONS = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
MAP_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}
# nuPlan TrackedObjectType names of gt_names; the first four are agents (AGENT_TYPES), the rest static.
AGENT_CLASSES = ("vehicle", "pedestrian", "bicycle", "ego")
STATIC_CLASSES = ("traffic_cone", "barrier", "czone_sign", "generic_object")
CLASSES = AGENT_CLASSES + STATIC_CLASSES


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        root = module.split(".")[0]
        if root == "numpy" or (module in ("builtins", "collections", "copyreg", "_codecs") and name != "eval"):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}: logs hold builtins and numpy only")


def load_pickle(path: Path):
    data = Path(path).read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # numpy-1.x pickles name numpy.core
        return _SafeUnpickler(io.BytesIO(data)).load()


@dataclass(frozen=True)
class LogFrames:
    """All F frames of one log, A annotations in total (struct of arrays, float64 unless noted)."""

    path: str
    log_name: str
    map_location: str
    token: np.ndarray  # (F,) str
    timestamp_us: np.ndarray  # (F,) int64
    scene_token: np.ndarray  # (F,) str, the frame's `scene_token` metadata field
    ego_translation: np.ndarray  # (F, 3) raw ego2global_translation
    ego_rotation: np.ndarray  # (F, 4) raw quaternion (w, x, y, z)
    ego_dynamic_state: np.ndarray  # (F, 4) raw [vx, vy, ax, ay]
    ego_pose: np.ndarray  # (F, 3) global rear-axle (x, y, yaw)
    driving_command: np.ndarray  # (F, 4) int64
    roadblock_ids: list[list[str]]  # F lists
    traffic_lights: list[list[tuple[str, bool]]]  # F lists of (lane_connector_id, is_red)
    lidar_path: list[str | None]
    ann_frame: np.ndarray  # (A,) int64 frame index of each annotation
    ann_box: np.ndarray  # (A, 7) [x, y, z, length, width, height, yaw], ego frame of its frame
    ann_velocity: np.ndarray  # (A, 3) ego frame of its frame
    ann_name: np.ndarray  # (A,) str class name
    ann_instance_token: np.ndarray  # (A,) str
    ann_track_token: np.ndarray  # (A,) str
    cameras: CameraEntries  # the frames' `cams` entries

    @property
    def num_frames(self) -> int:
        return len(self.token)

    @property
    def ego_velocity(self) -> np.ndarray:
        """(F, 2) float32, as NAVSIM's EgoStatus keeps it."""
        return self.ego_dynamic_state[:, :2].astype(np.float32)

    @property
    def ego_acceleration(self) -> np.ndarray:
        """(F, 2) float32."""
        return self.ego_dynamic_state[:, 2:4].astype(np.float32)

    def ann_global(self) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (A, 3) (x, y, heading) and velocities (A, 2) in the global frame (spec §5)."""
        ego = self.ego_pose[self.ann_frame]  # (A, 3)
        xy = rotate(self.ann_box[:, :2], ego[:, 2]) + ego[:, :2]
        heading = wrap(wrap(self.ann_box[:, 6] + ego[:, 2]))
        velocity = rotate(self.ann_velocity[:, :2], ego[:, 2])
        return np.column_stack([xy, heading]), velocity


def _float_array(value, shape: tuple, path, token, field) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LogFormatError(path, f"not numeric ({exc})", token, field) from None
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        if not (arr.size == 0 and len(shape) == 2 and shape[0] is None):
            raise LogFormatError(path, f"expected shape {tuple('N' if s is None else s for s in shape)}, got {arr.shape}", token, field)
        arr = arr.reshape(0, shape[1])
    return arr


def _str_list(value, n: int | None, path, token, field) -> list[str]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise LogFormatError(path, "expected a list of str", token, field)
    if n is not None and len(value) != n:
        raise LogFormatError(path, f"expected {n} entries (as gt_boxes), got {len(value)}", token, field)
    return list(value)


_REQUIRED = (
    "token", "timestamp", "log_name", "scene_token", "map_location", "roadblock_ids", "traffic_lights",
    "ego2global_translation", "ego2global_rotation", "ego_dynamic_state", "driving_command", "anns",
)
_ANN_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "instance_tokens", "track_tokens")


def read_log(path: Path) -> LogFrames:
    """Load and check every frame of a log. Raises :class:`LogFormatError` naming file, frame and field."""
    path = Path(path)
    try:
        frames = load_pickle(path)
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError) as exc:
        raise LogFormatError(path, f"not a readable log pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(frames, list) or not frames:
        raise LogFormatError(path, f"expected a non-empty list of frame dicts, got {type(frames).__name__}")

    cols: dict[str, list] = {k: [] for k in ("token", "ts", "scene", "tr", "rot", "dyn", "cmd", "rb", "tl", "lidar")}
    ann: dict[str, list] = {k: [] for k in ("frame", "box", "vel", "name", "inst", "track")}
    log_name = map_location = None
    for i, frame in enumerate(frames):
        token = frame.get("token") if isinstance(frame, dict) else None
        label = token if isinstance(token, str) else f"#{i}"
        if not isinstance(frame, dict):
            raise LogFormatError(path, f"frame #{i} is a {type(frame).__name__}, not a dict", label)
        for key in _REQUIRED:
            if key not in frame:
                raise LogFormatError(path, "missing key", label, key)
        if not isinstance(token, str) or not token:
            raise LogFormatError(path, "token must be a non-empty str", label, "token")
        ts = frame["timestamp"]
        if isinstance(ts, (bool, float)) or not isinstance(ts, (int, np.integer)):
            raise LogFormatError(path, f"timestamp must be an int of µs, got {type(ts).__name__}", label, "timestamp")
        for key in ("log_name", "scene_token", "map_location"):
            if not isinstance(frame[key], str):
                raise LogFormatError(path, "must be a str", label, key)
        location = MAP_ALIASES.get(frame["map_location"], frame["map_location"])
        if location not in MAP_LOCATIONS:
            raise LogFormatError(path, f"unknown nuPlan map location {frame['map_location']!r}", label, "map_location")
        if log_name is None:
            log_name, map_location = frame["log_name"], location
        elif frame["log_name"] != log_name or location != map_location:
            raise LogFormatError(path, "log_name/map_location change within one log", label, "log_name")
        tl = frame["traffic_lights"]
        if not isinstance(tl, (list, tuple)) or not all(isinstance(e, (list, tuple)) and len(e) == 2 for e in tl):
            raise LogFormatError(path, "expected a list of (lane_connector_id, is_red) pairs", label, "traffic_lights")
        cmd = np.asarray(frame["driving_command"])
        if cmd.shape != (4,) or not np.issubdtype(cmd.dtype, np.number):
            raise LogFormatError(path, f"expected a numeric (4,) one-hot, got shape {cmd.shape}", label, "driving_command")
        anns = frame["anns"]
        if not isinstance(anns, dict):
            raise LogFormatError(path, "must be a dict", label, "anns")
        for key in _ANN_KEYS:
            if key not in anns:
                raise LogFormatError(path, "missing key", label, f"anns.{key}")
        boxes = _float_array(anns["gt_boxes"], (None, 7), path, label, "anns.gt_boxes")
        n = len(boxes)
        velocity = _float_array(anns["gt_velocity_3d"], (n, 3), path, label, "anns.gt_velocity_3d")
        names = _str_list(anns["gt_names"], n, path, label, "anns.gt_names")
        unknown = sorted(set(names) - set(CLASSES))
        if unknown:
            raise LogFormatError(path, f"unknown classes {unknown}", label, "anns.gt_names")
        cols["token"].append(token)
        cols["ts"].append(int(ts))
        cols["scene"].append(frame["scene_token"])
        cols["tr"].append(_float_array(frame["ego2global_translation"], (3,), path, label, "ego2global_translation"))
        cols["rot"].append(_float_array(frame["ego2global_rotation"], (4,), path, label, "ego2global_rotation"))
        cols["dyn"].append(_float_array(frame["ego_dynamic_state"], (4,), path, label, "ego_dynamic_state"))
        cols["cmd"].append(cmd.astype(np.int64))
        cols["rb"].append([str(r) for r in _str_list(frame["roadblock_ids"], None, path, label, "roadblock_ids")])
        cols["tl"].append([(str(c), bool(r)) for c, r in tl])
        lidar = frame.get("lidar_path")
        cols["lidar"].append(lidar if isinstance(lidar, str) else None)
        ann["frame"].append(np.full(n, i, dtype=np.int64))
        ann["box"].append(boxes)
        ann["vel"].append(velocity)
        ann["name"].extend(names)
        ann["inst"].extend(_str_list(anns["instance_tokens"], n, path, label, "anns.instance_tokens"))
        ann["track"].extend(_str_list(anns["track_tokens"], n, path, label, "anns.track_tokens"))

    for key in ("tr", "rot", "dyn"):
        stacked = np.stack(cols[key])
        if not np.isfinite(stacked).all():
            bad = int(np.flatnonzero(~np.isfinite(stacked).all(axis=1))[0])
            field = {"tr": "ego2global_translation", "rot": "ego2global_rotation", "dyn": "ego_dynamic_state"}[key]
            raise LogFormatError(path, "holds NaN/inf", cols["token"][bad], field)
        cols[key] = stacked
    tokens = np.array(cols["token"], dtype=object)
    if len(set(cols["token"])) != len(tokens):
        dup = next(t for t in cols["token"] if cols["token"].count(t) > 1)
        raise LogFormatError(path, "duplicate frame token", dup, "token")
    return LogFrames(
        path=str(path),
        log_name=log_name,
        map_location=map_location,
        token=tokens,
        timestamp_us=np.array(cols["ts"], dtype=np.int64),
        scene_token=np.array(cols["scene"], dtype=object),
        ego_translation=cols["tr"],
        ego_rotation=cols["rot"],
        ego_dynamic_state=cols["dyn"],
        ego_pose=np.column_stack([cols["tr"][:, 0], cols["tr"][:, 1], yaw_from_quaternion(cols["rot"])]),
        driving_command=np.stack(cols["cmd"]),
        roadblock_ids=cols["rb"],
        traffic_lights=cols["tl"],
        lidar_path=cols["lidar"],
        ann_frame=np.concatenate(ann["frame"]),
        ann_box=np.concatenate(ann["box"]),
        ann_velocity=np.concatenate(ann["vel"]),
        ann_name=np.array(ann["name"], dtype=object),
        ann_instance_token=np.array(ann["inst"], dtype=object),
        ann_track_token=np.array(ann["track"], dtype=object),
        cameras=read_cameras(frames, path),
    )
