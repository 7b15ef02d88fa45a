"""Bird's-eye-view raster of a scene from the tables, patchified into tokens.

The synthetic world's camera images are honest but plain, and a random frozen backbone says little
about them; the BEV encoder gives the decoder what a perception stack would: where the road and the
route are, who is around and where they came from, and which signals are red. It reads only the
ingest tables (map, frames, agents, traffic lights, scene route) at the scene's current frame and
its history — nothing of the future.

Raster: ``C`` channels × H × W pixels in the ego rear-axle frame of the current frame, row 0 at the
far end (x = ``x_range[1]``), column 0 on the left (y = ``y_range[1]``); pixel (r, c) covers
x ∈ [x1 − (r+1)·res, x1 − r·res), y ∈ [y1 − (c+1)·res, y1 − c·res). Values in [0, 1]. Tokens:
non-overlapping ``patch`` × ``patch`` squares, row-major, each flattened channel-major, so
``T = (H/patch)·(W/patch)`` and ``D = C·patch²``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from clear_data.errors import ConfigError
from clear_data.geometry import box_corners, ego_corners
from clear_data.maps.api import MapApi

CHANNELS = ("drivable", "lanes", "route", "vehicles", "vulnerable", "static", "history", "red_light", "green_light")
VULNERABLE = ("pedestrian", "bicycle")
STATIC = ("traffic_cone", "barrier", "czone_sign", "generic_object")


@dataclass(frozen=True)
class BevConfig:
    x_range: tuple[float, float] = (-16.0, 48.0)  # m, behind / ahead of the rear axle
    y_range: tuple[float, float] = (-32.0, 32.0)  # m, right / left
    resolution: float = 1.0  # m per pixel
    patch: int = 8  # pixels per token side
    history_frames: int = 3  # past frames drawn into "history" (2 Hz), fading with age

    def __post_init__(self) -> None:
        h, w = self.shape
        if h * self.resolution != self.x_range[1] - self.x_range[0] or w * self.resolution != self.y_range[1] - self.y_range[0]:
            raise ConfigError(f"bev: ranges {self.x_range}, {self.y_range} are not whole multiples of {self.resolution} m")
        if h % self.patch or w % self.patch:
            raise ConfigError(f"bev: raster {h}×{w} px does not split into {self.patch}-pixel patches")

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return (round((self.x_range[1] - self.x_range[0]) / self.resolution),
                round((self.y_range[1] - self.y_range[0]) / self.resolution))

    @property
    def num_tokens(self) -> int:
        h, w = self.shape
        return (h // self.patch) * (w // self.patch)

    @property
    def token_dim(self) -> int:
        return len(CHANNELS) * self.patch ** 2

    @property
    def radius(self) -> float:
        """Half-diagonal of the raster around the rear axle: map objects beyond it cannot show."""
        return float(np.hypot(max(map(abs, self.x_range)), max(map(abs, self.y_range))))


@dataclass(frozen=True)
class SceneView:
    """What the raster of one scene draws, all in the global frame."""

    ego_pose: np.ndarray  # (3,) current rear-axle pose
    route_blocks: list[str]  # roadblock ids of the current frame's route
    agents: np.ndarray  # (A, 5) current boxes: x, y, heading, length, width
    categories: list[str]  # A categories
    history: list[np.ndarray]  # per past frame (newest first) (A_k, 5) agent boxes, and the ego
    red: list[int]  # lane connector ids with a red light at the current frame
    green: list[int]


def _to_pixels(xy: np.ndarray, ego: np.ndarray, config: BevConfig) -> np.ndarray:
    """Global (..., 2) → continuous pixel coordinates (..., 2) as (column, row) for Pillow."""
    c, s = np.cos(ego[2]), np.sin(ego[2])
    d = xy - ego[:2]
    x = c * d[..., 0] + s * d[..., 1]
    y = -s * d[..., 0] + c * d[..., 1]
    col = (config.y_range[1] - y) / config.resolution
    row = (config.x_range[1] - x) / config.resolution
    return np.stack([col, row], axis=-1)


class _Layer:
    """One channel being drawn (Pillow 'L' image; Pillow rounds vertices to pixel centres, so −½)."""

    def __init__(self, shape: tuple[int, int]):
        self.image = Image.new("L", (shape[1], shape[0]), 0)
        self.draw = ImageDraw.Draw(self.image)

    def polygons(self, rings: list[np.ndarray], value: int = 255) -> None:
        for ring in rings:
            if len(ring) >= 3:
                self.draw.polygon((ring - 0.5).ravel().tolist(), fill=value)

    def lines(self, lines: list[np.ndarray], value: int = 255) -> None:
        for line in lines:
            if len(line) >= 2:
                self.draw.line((line - 0.5).ravel().tolist(), fill=value, width=1)

    def array(self) -> np.ndarray:
        return np.asarray(self.image, dtype=np.uint8)


def _rings(geoms) -> list[np.ndarray]:
    out = []
    for g in geoms:
        if g is None or g.is_empty:
            continue
        for part in getattr(g, "geoms", [g]):
            out.append(np.asarray(part.exterior.coords)[:, :2])
    return out


def _box_rings(boxes: np.ndarray) -> np.ndarray:
    """(A, 5) x, y, heading, length, width → corners (A, 4, 2)."""
    return box_corners(boxes[:, :3], boxes[:, 3] / 2.0, boxes[:, 4] / 2.0) if len(boxes) else np.zeros((0, 4, 2))


def rasterize(view: SceneView, world: MapApi, config: BevConfig) -> np.ndarray:
    """The scene's raster, (C, H, W) uint8 (255 = present)."""
    ego = np.asarray(view.ego_pose, dtype=np.float64)
    px = lambda xy: _to_pixels(np.asarray(xy, dtype=np.float64), ego, config)  # noqa: E731
    layers = {name: _Layer(config.shape) for name in CHANNELS}

    blocks = world.proximal_blocks(ego[0], ego[1], config.radius)
    lanes = np.concatenate([world.blocks.interior[b] for b in blocks]) if len(blocks) else np.zeros(0, np.int64)
    isect, park = world.areas_near(ego[0], ego[1], config.radius)
    drivable = list(world.lanes.polygon[lanes]) + list(world.intersections[isect]) + list(world.carparks[park])
    layers["drivable"].polygons([px(r) for r in _rings(drivable)])
    layers["lanes"].lines([px(np.asarray(b.coords)[:, :2]) for b in world.lanes.baseline[lanes] if b is not None])
    route = [world.blocks.lookup(b) for b in view.route_blocks]
    layers["route"].polygons([px(r) for r in _rings(world.blocks.polygon[[b for b in route if b >= 0]])])
    for name, ids in (("red_light", view.red), ("green_light", view.green)):
        rows = [world.lanes.row(int(i), 1) for i in ids]
        layers[name].polygons([px(r) for r in _rings(world.lanes.polygon[[r for r in rows if r >= 0]])])

    corners = px(_box_rings(view.agents))  # (A, 4, 2)
    for name, classes in (("vehicles", ("vehicle",)), ("vulnerable", VULNERABLE), ("static", STATIC)):
        layers[name].polygons([corners[i] for i, c in enumerate(view.categories) if c in classes])
    for age, boxes in reversed(list(enumerate(view.history, start=1))):  # oldest first, newer over it
        value = round(255 * (1.0 - age / (len(view.history) + 1)))
        layers["history"].polygons(list(px(_box_rings(boxes))), value)
    return np.stack([layers[name].array() for name in CHANNELS])


def ego_box(pose: np.ndarray) -> np.ndarray:
    """The ego's footprint as a (1, 5) box row (centre, heading, length, width) for the history channel."""
    corners = ego_corners(np.asarray(pose, dtype=np.float64))  # (4, 2) FL, RL, RR, FR
    centre = corners.mean(axis=0)
    length = float(np.hypot(*(corners[0] - corners[1])))
    width = float(np.hypot(*(corners[0] - corners[3])))
    return np.array([[centre[0], centre[1], pose[2], length, width]])


def patchify(raster: np.ndarray, patch: int) -> np.ndarray:
    """(C, H, W) → (T, C·patch²) tokens, patches row-major, each flattened channel-major."""
    c, h, w = raster.shape
    grid = raster.reshape(c, h // patch, patch, w // patch, patch)  # (C, Hp, p, Wp, p)
    return grid.transpose(1, 3, 0, 2, 4).reshape((h // patch) * (w // patch), c * patch * patch)


def unpatchify(tokens: np.ndarray, config: BevConfig) -> np.ndarray:
    """Inverse of :func:`patchify`: (T, D) → (C, H, W)."""
    h, w = config.shape
    p, c = config.patch, len(CHANNELS)
    grid = np.asarray(tokens).reshape(h // p, w // p, c, p, p)
    return grid.transpose(2, 0, 3, 1, 4).reshape(c, h, w)


def in_view(points: np.ndarray, ego: np.ndarray, config: BevConfig) -> np.ndarray:
    """Which global points (N, 2) fall inside the raster.  → (N,) bool"""
    pix = _to_pixels(np.asarray(points, dtype=np.float64), np.asarray(ego, dtype=np.float64), config)
    h, w = config.shape
    return (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)


__all__ = ["CHANNELS", "BevConfig", "SceneView", "ego_box", "in_view", "patchify", "rasterize", "unpatchify"]
