"""The ``cams`` entries of a log: where each frame's camera images are and how each camera sits.

NAVSIM reads an image from ``sensor_blobs/<split>/<data_path>`` and places lidar-frame points on
it through ``sensor2lidar_*`` and ``cam_intrinsic`` (../shared/spec/navsim-logs.md §2.3). Ingest
keeps those fields per frame and camera in the ``cameras`` table, with the image's resolved path
and whether it exists, so a stage that reads images (``features --encoder vjepa2``) fails with a
named error on a missing one instead of reading a blank.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from clear_data.errors import LogFormatError
from clear_data.tables import digest_json
from clear_data.tables.codecs import nested

CAMERAS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
_FIELDS = {"sensor2lidar_rotation": (3, 3), "sensor2lidar_translation": (3,), "cam_intrinsic": (3, 3)}


@dataclass(frozen=True)
class CameraEntries:
    """R = (frames × cameras present) camera entries of one log, frame-major."""

    frame_index: np.ndarray  # (R,) int64
    camera: list[str]  # R names from CAMERAS
    data_path: list[str | None]  # relative to sensor_blobs/<split>/; None when the entry has none
    sensor2lidar_rotation: np.ndarray  # (R, 3, 3)
    sensor2lidar_translation: np.ndarray  # (R, 3) m
    cam_intrinsic: np.ndarray  # (R, 3, 3) px
    lidar2ego_translation: np.ndarray  # (R, 3) m, the frame's
    lidar2ego_rotation: np.ndarray  # (R, 4) quaternion (w, x, y, z), the frame's


def _array(value, shape: tuple, path, token, field) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise LogFormatError(path, "not numeric", token, field) from None
    if arr.shape != shape or not np.isfinite(arr).all():
        raise LogFormatError(path, f"expected a finite array of shape {shape}, got {arr.shape}", token, field)
    return arr


def read_cameras(frames: list[dict], path) -> CameraEntries:
    """Camera entries of every frame (frames without ``cams`` contribute none). A malformed entry raises
    :class:`LogFormatError` naming the file, frame and field (``cams.CAM_F0.cam_intrinsic``)."""
    rows: dict[str, list] = {k: [] for k in ("frame", "camera", "data_path", *_FIELDS, "l2e_t", "l2e_r")}
    for i, frame in enumerate(frames):
        cams, token = frame.get("cams"), frame.get("token")
        if cams is None:
            continue
        if not isinstance(cams, dict):
            raise LogFormatError(path, "must be a dict of camera entries", token, "cams")
        l2e_t = _array(frame.get("lidar2ego_translation", np.zeros(3)), (3,), path, token, "lidar2ego_translation")
        l2e_r = _array(frame.get("lidar2ego_rotation", [1.0, 0.0, 0.0, 0.0]), (4,), path, token, "lidar2ego_rotation")
        for name in CAMERAS:
            entry = cams.get(name, cams.get(name.lower()))
            if entry is None:
                continue
            if not isinstance(entry, dict):
                raise LogFormatError(path, "must be a dict", token, f"cams.{name}")
            data_path = entry.get("data_path")
            if data_path is not None and not isinstance(data_path, str):
                raise LogFormatError(path, "must be a str", token, f"cams.{name}.data_path")
            rows["frame"].append(i)
            rows["camera"].append(name)
            rows["data_path"].append(data_path)
            for key, shape in _FIELDS.items():
                if key not in entry:
                    raise LogFormatError(path, "missing key", token, f"cams.{name}.{key}")
                rows[key].append(_array(entry[key], shape, path, token, f"cams.{name}.{key}"))
            rows["l2e_t"].append(l2e_t)
            rows["l2e_r"].append(l2e_r)

    def stack(key: str, shape: tuple) -> np.ndarray:
        return np.stack(rows[key]) if rows[key] else np.zeros((0, *shape))

    return CameraEntries(
        frame_index=np.array(rows["frame"], dtype=np.int64),
        camera=rows["camera"],
        data_path=rows["data_path"],
        sensor2lidar_rotation=stack("sensor2lidar_rotation", (3, 3)),
        sensor2lidar_translation=stack("sensor2lidar_translation", (3,)),
        cam_intrinsic=stack("cam_intrinsic", (3, 3)),
        lidar2ego_translation=stack("l2e_t", (3,)),
        lidar2ego_rotation=stack("l2e_r", (4,)),
    )


def image_root(navsim_logs: Path) -> Path:
    """NAVSIM's layout puts ``sensor_blobs/`` beside ``navsim_logs/``: the default ``--sensor-blobs`` for a
    ``--navsim-logs`` folder (the folder itself or a split folder inside it)."""
    navsim_logs = Path(navsim_logs).resolve()
    for folder in (navsim_logs, *navsim_logs.parents):
        if folder.name == "navsim_logs":
            return folder.parent / "sensor_blobs"
    return navsim_logs.parent / "sensor_blobs"


def images_digest(sensor_blobs: Path | None, split: str, log_name: str) -> str:
    """A cheap fingerprint of a log's image folder (names, sizes, mtimes): ingest redoes the log's
    ``cameras`` shard when images appear, vanish or change, without hashing every JPEG."""
    if sensor_blobs is None:
        return digest_json(None)
    folder = Path(sensor_blobs) / split / log_name
    listing = []
    if folder.is_dir():
        for camera in sorted(os.scandir(folder), key=lambda e: e.name):
            if camera.is_dir():
                listing += [(camera.name, e.name, e.stat().st_size, e.stat().st_mtime_ns)
                            for e in sorted(os.scandir(camera.path), key=lambda e: e.name)]
    return digest_json(listing)


def cameras_table(entries: CameraEntries, log_name: str, tokens: np.ndarray, sensor_blobs: Path | None,
                  split: str) -> pa.Table:
    """One row per frame and camera; ``image_path`` is absolute (null without a sensor root or data_path)."""
    root = None if sensor_blobs is None else Path(sensor_blobs).resolve() / split
    paths = [None if root is None or p is None else str(root / p) for p in entries.data_path]
    exists = [p is not None and os.path.isfile(p) for p in paths]
    n = len(entries.camera)
    return pa.table({
        "log_name": pa.array([log_name] * n, pa.string()),
        "frame_token": pa.array(tokens[entries.frame_index].tolist(), pa.string()),
        "frame_index": pa.array(entries.frame_index, pa.int64()),
        "camera": pa.array(entries.camera, pa.string()),
        "data_path": pa.array(entries.data_path, pa.string()),
        "image_path": pa.array(paths, pa.string()),
        "image_exists": pa.array(exists, pa.bool_()),
        "cam_intrinsic": nested(entries.cam_intrinsic, pa.float64()),
        "sensor2lidar_rotation": nested(entries.sensor2lidar_rotation, pa.float64()),
        "sensor2lidar_translation": nested(entries.sensor2lidar_translation, pa.float64()),
        "lidar2ego_translation": nested(entries.lidar2ego_translation, pa.float64()),
        "lidar2ego_rotation": nested(entries.lidar2ego_rotation, pa.float64()),
    })
