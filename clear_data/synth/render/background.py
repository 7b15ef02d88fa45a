"""Sky and bare ground behind everything, and the haze that makes distant ground fade into the sky.

Both depend only on where the ground plane lies relative to the camera (its up direction and
height in camera coordinates) and on the intrinsic — not on the ego's position or heading — so
they are computed once per camera mounting and size and reused for every frame. Per pixel, the
viewing ray r = K⁻¹ (u, v, 1) gives the sine of its elevation, sin e = r̂ · up:

* sin e > 0: sky, a gradient from the horizon colour to the zenith colour;
* sin e < 0: ground, hit at distance h / (−sin e); the fog fraction 1 − exp(−d / FOG_DISTANCE)
  later blends whatever was drawn on the ground toward the horizon haze.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from clear_data.synth.render import palette
from clear_data.synth.render.camera import CameraModel

FOG_START = 0.05  # fog fractions below this (ground nearer than ~13 m) are dropped, the rest rescaled
_CACHE: dict[bytes, "Background"] = {}
_CACHE_MAX = 32


@dataclass(frozen=True)
class Background:
    image: Image.Image  # RGB: sky above the horizon, bare ground below
    box: tuple[int, int, int, int] | None  # (left, top, right, bottom) px of the rows the haze touches
    haze: Image.Image | None  # RGB: the horizon colour, the size of box
    fog: Image.Image | None  # L: 255 · fog fraction within box

    def apply_haze(self, image: Image.Image) -> None:
        """Blend the haze over ``image`` in place (it must be the size of the background)."""
        if self.box is not None:
            image.paste(self.haze, self.box, self.fog)


def _build(up: np.ndarray, height: float, intrinsic: np.ndarray, size: tuple[int, int]) -> Background:
    width, rows = size
    k_inv = np.linalg.inv(intrinsic)
    u = np.arange(width, dtype=np.float64) + 0.5  # pixel centres
    v = np.arange(rows, dtype=np.float64) + 0.5
    # elevation sine of the ray through every pixel centre: (r · up) / |r|, r = K⁻¹ (u, v, 1)
    ray_x = k_inv[0, 0] * u[None, :] + k_inv[0, 1] * v[:, None] + k_inv[0, 2]  # (H, W)
    ray_y = k_inv[1, 1] * v[:, None] + k_inv[1, 2] + 0.0 * u[None, :]
    ray_z = np.ones_like(ray_x)
    norm = np.sqrt(ray_x * ray_x + ray_y * ray_y + ray_z * ray_z)
    sin_e = (ray_x * up[0] + ray_y * up[1] + ray_z * up[2]) / norm  # (H, W)

    sky_t = np.clip(sin_e / 0.55, 0.0, 1.0) ** 0.6  # 0 at the horizon, 1 high up
    zenith, horizon, ground = (np.array(c, dtype=np.float64) for c in
                               (palette.SKY_ZENITH, palette.SKY_HORIZON, palette.GROUND))
    sky = horizon + sky_t[..., None] * (zenith - horizon)  # (H, W, 3)
    below = sin_e < 0.0
    image = np.where(below[..., None], ground, sky)
    distance = np.where(below, max(height, 0.05) / np.maximum(-sin_e, 1e-9), np.inf)  # (H, W) m along the ray
    fog = np.where(below, 1.0 - np.exp(-distance / palette.FOG_DISTANCE), 0.0)
    fog = np.clip((fog - FOG_START) / (1.0 - FOG_START), 0.0, 1.0)  # none on the nearest ground: fewer rows to blend
    mask = np.rint(255.0 * fog).astype(np.uint8)  # (H, W)
    used = np.flatnonzero(mask.any(axis=1))
    image = Image.fromarray(np.rint(image).astype(np.uint8), "RGB")
    if not len(used):
        return Background(image, None, None, None)
    box = (0, int(used[0]), width, int(used[-1]) + 1)
    haze = Image.new("RGB", (width, box[3] - box[1]), palette.rgb(palette.SKY_HORIZON))
    return Background(image, box, haze, Image.fromarray(mask[box[1]:box[3]], "L"))


def background(camera: CameraModel) -> Background:
    """The (cached) background of ``camera``; the ground is the map plane z = 0. It is built from the
    rounded mounting (the cache key), so it is a pure function of the key whatever frame came first."""
    up = np.round(camera.up, 9)  # (3,)
    height = round(float(camera.position_local[2]), 6)
    intrinsic = np.round(camera.intrinsic, 9)
    key = np.concatenate([up, [height], intrinsic.ravel(), np.array(camera.size, dtype=np.float64)]).tobytes()
    found = _CACHE.get(key)
    if found is None:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.pop(next(iter(_CACHE)))
        found = _CACHE[key] = _build(up, height, intrinsic, camera.size)
    return found
