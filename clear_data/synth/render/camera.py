"""The pinhole camera of one frame, built from the log's own fields and nothing else, so that
whatever reads the log with NAVSIM's projection code sees the image this renderer drew.

Chain (every step a 4 × 4 rigid transform, column vectors):

    map local ──(+ origin)──▶ global ──(ego2global⁻¹)──▶ ego ──(lidar2ego⁻¹)──▶ lidar
              ──(sensor2lidar⁻¹)──▶ camera (x right, y down, z forward) ──(K)──▶ pixels

The last step is NAVSIM's ``visualization/camera.py::_transform_pcs_to_images``: lidar-frame
points go to the camera through ``inv(sensor2lidar_rotation)`` and ``sensor2lidar_translation``,
then ``u = (K p)_x / (K p)_z``. Pixel coordinates are continuous with pixel i covering [i, i + 1),
so ``int(u)`` (what NAVSIM's drawing does) is the pixel a point lands in.

The logs hold ``gt_boxes`` in the ego frame (what the metrics read) and NAVSIM's box overlay
(``add_annotations_to_camera_ax``) reads them as lidar-frame boxes; log_writer makes the two agree
with lidar2ego = identity and the cameras' mounting in sensor2lidar. This module reads lidar2ego
from the frame either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ConfigError
from clear_data.synth.log_writer import INTRINSIC

NATIVE_SIZE = (1920, 1080)  # (width, height) px of the image log_writer.INTRINSIC describes (NAVSIM's cameras)
NEAR = 0.1  # m: the near clipping plane; nothing closer to the camera than this is drawn
CLIP_MARGIN = 2.0  # px: the side clipping planes sit this far outside the image


def scaled_intrinsic(size: tuple[int, int], intrinsic: np.ndarray = INTRINSIC,
                     native: tuple[int, int] = NATIVE_SIZE) -> np.ndarray:
    """The intrinsic of a ``size = (width, height)`` image of the camera that ``intrinsic`` describes at
    ``native`` size: focal lengths and principal point scale with the image (pixel i covers [i, i+1)).
    This is the matrix to write into the log's ``cam_intrinsic`` when images are written at ``size``.  → (3, 3)
    """
    width, height = size
    if width <= 0 or height <= 0:
        raise ConfigError(f"image size must be positive, got {size}")
    scale = np.diag([width / native[0], height / native[1], 1.0])
    return scale @ np.asarray(intrinsic, dtype=np.float64)


def with_image_size(frames: list[dict], size: tuple[int, int]) -> list[dict]:
    """Copies of log frames whose every camera carries ``scaled_intrinsic(size)``: the log to write next to
    ``size`` images (the input frames are not changed; arrays other than the intrinsics are shared)."""
    k = scaled_intrinsic(size)
    out = []
    for frame in frames:
        cams = {name: {**cam, "cam_intrinsic": k.copy()} for name, cam in frame["cams"].items()}
        out.append({**frame, "cams": cams})
    return out


def image_intrinsic(log_intrinsic: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The intrinsic of the image drawn at ``size``. A log written for ``size`` images already carries
    ``scaled_intrinsic(size)`` and is used as is; any other matrix is taken to describe a ``NATIVE_SIZE``
    image and is scaled to ``size`` (at ``NATIVE_SIZE`` both readings agree).  → (3, 3)
    """
    log_intrinsic = np.asarray(log_intrinsic, dtype=np.float64)
    if np.allclose(log_intrinsic, scaled_intrinsic(size), rtol=0.0, atol=1e-9):
        return log_intrinsic
    return scaled_intrinsic(size, log_intrinsic)


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first).  (4,) → (3, 3)"""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rigid(rotation: np.ndarray, translation) -> np.ndarray:
    """4 × 4 transform p ↦ R p + t."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def lidar_to_camera(cam: dict) -> np.ndarray:
    """NAVSIM's lidar2cam: ``inv(sensor2lidar_rotation)``, translation ``-inv(R) t``.  → (4, 4)"""
    r_inv = np.linalg.inv(np.asarray(cam["sensor2lidar_rotation"], dtype=np.float64))
    t = np.asarray(cam["sensor2lidar_translation"], dtype=np.float64)
    return rigid(r_inv, -(r_inv @ t))


def ego_to_lidar(frame: dict) -> np.ndarray:
    """Inverse of the frame's lidar2ego (translation + (w, x, y, z) rotation).  → (4, 4)"""
    r = quaternion_matrix(frame["lidar2ego_rotation"])
    t = np.asarray(frame["lidar2ego_translation"], dtype=np.float64)
    return rigid(r.T, -(r.T @ t))


def local_to_ego(frame: dict, origin: np.ndarray) -> np.ndarray:
    """Map-local metres (global minus ``origin``) into the frame's ego frame.  → (4, 4)

    The origin is subtracted from the ego's global translation first, so no UTM-sized number ever
    meets a rotation (float64 keeps the difference exact to well below a millimetre).
    """
    r = quaternion_matrix(frame["ego2global_rotation"])
    t = np.asarray(frame["ego2global_translation"], dtype=np.float64).copy()
    t[:2] -= np.asarray(origin, dtype=np.float64)[:2]
    return rigid(r.T, -(r.T @ t))


@dataclass(frozen=True)
class CameraModel:
    """One camera of one frame, drawing a ``size`` image."""

    name: str
    size: tuple[int, int]  # (width, height) px
    intrinsic: np.ndarray  # (3, 3) of the image being drawn
    ego_to_cam: np.ndarray  # (4, 4) ego frame → camera
    local_to_cam: np.ndarray  # (4, 4) map-local → camera

    @property
    def position_local(self) -> np.ndarray:
        """Camera centre in map-local metres.  → (3,)"""
        r, t = self.local_to_cam[:3, :3], self.local_to_cam[:3, 3]
        return -(r.T @ t)

    @property
    def up(self) -> np.ndarray:
        """The map's +z axis in camera coordinates.  → (3,)"""
        return self.local_to_cam[:3, 2].copy()

    def clip_planes(self) -> np.ndarray:
        """Near plane and the four side planes (``CLIP_MARGIN`` outside the image) as rows (a, b, c, d):
        a camera point p is kept where a·x + b·y + c·z + d ≥ 0.  → (5, 4)"""
        (fx, _, cx), (_, fy, cy) = self.intrinsic[0], self.intrinsic[1]
        w, h, m = self.size[0], self.size[1], CLIP_MARGIN
        return np.array([
            [0.0, 0.0, 1.0, -NEAR],
            [fx, 0.0, cx + m, 0.0],  # u ≥ -m
            [-fx, 0.0, w + m - cx, 0.0],  # u ≤ w + m
            [0.0, fy, cy + m, 0.0],  # v ≥ -m
            [0.0, -fy, h + m - cy, 0.0],  # v ≤ h + m
        ])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera points (..., 3) with z ≥ NEAR to continuous pixel coordinates (..., 2)."""
        k = self.intrinsic
        z = points[..., 2]
        u = (k[0, 0] * points[..., 0] + k[0, 1] * points[..., 1]) / z + k[0, 2]
        v = k[1, 1] * points[..., 1] / z + k[1, 2]
        return np.stack([u, v], axis=-1)


def camera_model(frame: dict, camera: str, origin: np.ndarray, size: tuple[int, int]) -> CameraModel:
    """The ``camera`` of ``frame`` (a log frame dict) drawing a ``size`` image; ``origin`` (2,) is the map's."""
    cam = frame["cams"][camera]
    ego_to_cam = lidar_to_camera(cam) @ ego_to_lidar(frame)
    return CameraModel(
        name=camera, size=(int(size[0]), int(size[1])), intrinsic=image_intrinsic(cam["cam_intrinsic"], size),
        ego_to_cam=ego_to_cam, local_to_cam=ego_to_cam @ local_to_ego(frame, origin),
    )


def transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4 × 4 transform to points (..., 3)."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]
