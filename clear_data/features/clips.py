"""The front-camera clip of each scene, read from the images the ``cameras`` table points to.

A clip is the scene's last ``frames`` history frames (the current one last) of CAM_F0, or of the
L0-F0-R0 panorama NAVSIM's planners stitch. A missing or unreadable image is a
:class:`SceneError` naming the scene, frame, camera and path — never a blank frame. Decoded
frames are kept in a small cache: consecutive scenes share all but one frame.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from PIL import Image

from clear_data.errors import SceneError
from clear_data.tables import Dataset

STITCH = ("CAM_L0", "CAM_F0", "CAM_R0")


@dataclass(frozen=True)
class ClipSpec:
    frames: int = 4  # history frames per clip, the current one last
    stitched: bool = False  # L0-F0-R0 side by side instead of CAM_F0 alone

    @property
    def cameras(self) -> tuple[str, ...]:
        return STITCH if self.stitched else ("CAM_F0",)


@dataclass(frozen=True)
class SceneClip:
    scene_token: str
    frame_tokens: list[str]  # oldest first


class ClipReader:
    """Images of one log by (frame token, camera), decoded on demand, a few kept."""

    def __init__(self, dataset: Dataset, split: str, log: str, spec: ClipSpec, keep: int = 16):
        cameras = dataset.read_shard("cameras", log, {"split": split},
                                     columns=["frame_token", "camera", "image_path", "image_exists"])
        self.paths = {(f, c): (p, e) for f, c, p, e in zip(*(cameras[k].to_pylist() for k in
                                                              ("frame_token", "camera", "image_path", "image_exists")))}
        self.spec = spec
        self.log = log
        self._cache: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self._keep = keep

    def scene_clips(self, scenes) -> list[SceneClip]:
        """The clip of every scene of a ``scenes`` table (scene_token, frame_tokens, num_history_frames)."""
        out = []
        for token, frames, history in zip(scenes["scene_token"].to_pylist(), scenes["frame_tokens"].to_pylist(),
                                          scenes["num_history_frames"].to_pylist()):
            past = frames[:history]
            picked = past[-self.spec.frames:]
            picked = [past[0]] * (self.spec.frames - len(picked)) + picked  # short history: repeat the oldest
            out.append(SceneClip(token, picked))
        return out

    def image(self, scene: str, frame: str, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 of one frame's camera."""
        key = (frame, camera)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        path, exists = self.paths.get(key, (None, False))
        if path is None:
            raise SceneError(scene, f"log {self.log}: frame {frame} has no {camera} entry with an image path "
                                    "(ingest with --sensor-blobs)")
        if not exists:
            raise SceneError(scene, f"log {self.log}: {camera} image of frame {frame} is missing: {path}")
        try:
            with Image.open(path) as im:
                array = np.asarray(im.convert("RGB"))
        except OSError as exc:
            raise SceneError(scene, f"log {self.log}: {camera} image of frame {frame} unreadable: {path} ({exc})") from None
        self._cache[key] = array
        if len(self._cache) > self._keep:
            self._cache.popitem(last=False)
        return array

    def clip(self, clip: SceneClip) -> np.ndarray:
        """(T, H, W', 3) uint8: CAM_F0, or the three cameras side by side."""
        frames = [np.concatenate([self.image(clip.scene_token, f, c) for c in self.spec.cameras], axis=1)
                  for f in clip.frame_tokens]
        shapes = {f.shape for f in frames}
        if len(shapes) > 1:
            raise SceneError(clip.scene_token, f"log {self.log}: clip frames of different sizes {sorted(shapes)}")
        return np.stack(frames)
