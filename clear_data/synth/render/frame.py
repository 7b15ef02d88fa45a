"""One camera image of one log frame, and a log's images written where NAVSIM reads them.

Order of painting (painter's algorithm, far to near where it matters):
background (sky, bare ground) → ground polygons in map order → haze over the ground by distance
→ solids (annotated boxes + signal hardware) sorted far to near, lamps on their heads.

Images go to ``sensor_root / cams[camera]["data_path"]`` — with ``sensor_root`` NAVSIM's
``sensor_blobs/<split>`` — as JPEG (fixed quality and subsampling, no metadata), through a
temporary file and a rename, so a reader never sees half an image and reruns are byte-identical.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from clear_data.errors import LogFormatError
from clear_data.synth.records import SynthMap
from clear_data.synth.render import palette
from clear_data.synth.render.background import background
from clear_data.synth.render.camera import CameraModel, camera_model
from clear_data.synth.render.raster import Canvas, draw_solids, fill_polygon_set
from clear_data.synth.render.scene import scene_of
from clear_data.synth.render.signals import REACH as SIGNAL_REACH
from clear_data.synth.render.signals import lamp_colours
from clear_data.synth.render.solids import Solids, annotation_solids, concat

JPEG_QUALITY = 90
JPEG_SUBSAMPLING = 2  # 4:2:0, stated so a Pillow default change cannot change the bytes
FRONT_CAMERAS = ("CAM_F0", "CAM_L0", "CAM_R0")


def _camera(frame: dict, world_map: SynthMap, camera: str, size) -> CameraModel:
    cams = frame.get("cams") or {}
    if camera not in cams:
        raise LogFormatError(frame.get("log_name", "<log>"), f"no camera {camera!r} (has {sorted(cams)})",
                             frame.get("token"), "cams")
    return camera_model(frame, camera, world_map.origin, size)


def _frame_solids(frame: dict, world_map: SynthMap, camera: CameraModel) -> Solids:
    """Annotated boxes and the signal hardware near the camera, in camera coordinates."""
    scene = scene_of(world_map)
    props = scene.signals
    near = np.flatnonzero(np.hypot(*(props.centres - camera.position_local[:2]).T) <= SIGNAL_REACH)
    hardware = props.solids
    hardware = Solids(hardware.corners, hardware.colours, hardware.ids, hardware.decals,
                      lamp_colours(props, frame.get("traffic_lights", [])), hardware.decal_owner).subset(near)
    boxes = annotation_solids(frame["anns"])
    return concat([boxes.transformed(camera.ego_to_cam), hardware.transformed(camera.local_to_cam)])


def render_arrays(frame: dict, world_map: SynthMap, camera: str, size: tuple[int, int],
                  with_ids: bool = False) -> tuple[Image.Image, np.ndarray | None]:
    """The image and, with ``with_ids``, the (H, W) int32 id image: per pixel the annotation index + 1
    of the box painted there last, a negative id for signal hardware, 0 for ground and sky."""
    cam = _camera(frame, world_map, camera, size)
    back = background(cam)
    canvas = Canvas(back.image.copy(), with_ids)
    fill_polygon_set(canvas, cam, scene_of(world_map).ground)
    back.apply_haze(canvas.image)
    sun = cam.local_to_cam[:3, :3] @ palette.SUN  # (3,) in the camera frame
    draw_solids(canvas, cam, _frame_solids(frame, world_map, cam), sun)
    ids = np.asarray(canvas.ids, dtype=np.int32) if with_ids else None
    return canvas.image, ids


def render_frame(frame: dict, world_map: SynthMap, camera: str, size: tuple[int, int] = (1920, 1080)) -> Image.Image:
    """RGB image (``size`` = (width, height)) of ``camera`` in a log frame dict (as log_writer.build_frames
    makes it: global ego pose, ego-frame boxes) of a log on ``world_map`` (local geometry; its ``origin``
    is handled here). The frame's ``cam_intrinsic`` is used as is when it equals ``scaled_intrinsic(size)``,
    otherwise it is read as the 1920 × 1080 intrinsic and scaled to ``size``."""
    return render_arrays(frame, world_map, camera, size)[0]


def save_jpeg(image: Image.Image, path: Path) -> Path:
    """Write atomically: temporary file in the same folder, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        image.save(tmp, format="JPEG", quality=JPEG_QUALITY, subsampling=JPEG_SUBSAMPLING, optimize=False)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_log_images(frames: list[dict], world_map: SynthMap, sensor_root: Path,
                     cameras: tuple[str, ...] = FRONT_CAMERAS, size: tuple[int, int] = (1920, 1080)) -> list[Path]:
    """Render and write every frame's ``cameras`` to ``sensor_root / data_path``; returns the paths, frame-major.
    The log written next to these images must carry ``scaled_intrinsic(size)`` as ``cam_intrinsic``
    (``with_image_size`` sets it); frames still carrying the 1920 × 1080 matrix render the same images."""
    root = Path(sensor_root)
    paths = []
    for frame in frames:
        for camera in cameras:
            image = render_frame(frame, world_map, camera, size)
            paths.append(save_jpeg(image, root / frame["cams"][camera]["data_path"]))
    return paths
