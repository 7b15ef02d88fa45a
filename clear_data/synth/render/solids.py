"""Upright boxes — annotated objects and signal hardware — and how their faces are lit.

A box is the NAVSIM annotation itself, ``[x, y, z, length, width, height, yaw]`` (z = centre
height, length along the heading), so what is drawn is exactly what a box overlay would outline.
Faces are convex quads; a face is seen when its outward normal points at the camera, so a box
needs no sorting of its own faces, only the painter's order between boxes (frame.py).

Shading multiplies the class colour by one factor per face, ``ambient + diffuse · max(0, n · sun)``
times a depth factor ``max(DEPTH_FLOOR, exp(-d / DEPTH_SCALE))``: it changes brightness, never hue.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ShapeError
from clear_data.synth.render import palette

# corner k has signs (x, y, z) of SIGNS[k] · (length, width, height) / 2 in the box frame
SIGNS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
# bottom, top, front (+x), back (−x), left (+y), right (−y); each a ring around its face
FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [1, 2, 6, 5], [0, 4, 7, 3], [2, 3, 7, 6], [0, 1, 5, 4]])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of upright boxes (N, 7) [x, y, z, l, w, h, yaw] in the boxes' own frame.  → (N, 8, 3)"""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    half = boxes[:, None, 3:6] * SIGNS[None] / 2  # (N, 8, 3)
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = c * half[..., 0] - s * half[..., 1]
    y = s * half[..., 0] + c * half[..., 1]
    return np.stack([x, y, half[..., 2]], axis=-1) + boxes[:, None, :3]


@dataclass(frozen=True)
class Solids:
    """N boxes given by their corners, plus M flat decals (lamps) drawn on top of their owner box."""

    corners: np.ndarray  # (N, 8, 3)
    colours: np.ndarray  # (N, 3) uint8, before shading
    ids: np.ndarray  # (N,) int64: annotation index + 1 for annotated objects, negative for map props
    decals: np.ndarray  # (M, 4, 3) quads
    decal_colours: np.ndarray  # (M, 3) uint8, drawn unshaded (lamps glow)
    decal_owner: np.ndarray  # (M,) index into the N boxes

    def __post_init__(self) -> None:
        n, m = len(self.corners), len(self.decals)
        if self.corners.shape[1:] != (8, 3) or self.colours.shape != (n, 3) or self.ids.shape != (n,) \
                or self.decals.shape[1:] != (4, 3) or self.decal_colours.shape != (m, 3) \
                or self.decal_owner.shape != (m,):
            raise ShapeError(f"Solids: inconsistent shapes: corners {self.corners.shape}, colours "
                             f"{self.colours.shape}, ids {self.ids.shape}, decals {self.decals.shape}")

    def __len__(self) -> int:
        return len(self.corners)

    def transformed(self, matrix: np.ndarray) -> "Solids":
        """The same solids under a 4 × 4 transform (e.g. into the camera frame)."""
        r, t = matrix[:3, :3], matrix[:3, 3]
        return Solids(self.corners @ r.T + t, self.colours, self.ids, self.decals @ r.T + t, self.decal_colours,
                      self.decal_owner)

    def subset(self, keep: np.ndarray) -> "Solids":
        """Boxes ``keep`` (sorted indices) and their decals."""
        keep = np.asarray(keep, dtype=np.int64)
        new_index = np.full(len(self.corners), -1, dtype=np.int64)
        new_index[keep] = np.arange(len(keep))
        mask = new_index[self.decal_owner] >= 0 if len(self.decal_owner) else np.zeros(0, dtype=bool)
        return Solids(self.corners[keep], self.colours[keep], self.ids[keep], self.decals[mask],
                      self.decal_colours[mask], new_index[self.decal_owner[mask]])


def empty_solids() -> Solids:
    return Solids(np.zeros((0, 8, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int64), np.zeros((0, 4, 3)),
                  np.zeros((0, 3), np.uint8), np.zeros(0, np.int64))


def concat(parts: list[Solids]) -> Solids:
    parts = [p for p in parts if len(p) or len(p.decals)]
    if not parts:
        return empty_solids()
    base = np.cumsum([0] + [len(p) for p in parts[:-1]])
    return Solids(np.concatenate([p.corners for p in parts]), np.concatenate([p.colours for p in parts]),
                  np.concatenate([p.ids for p in parts]), np.concatenate([p.decals for p in parts]),
                  np.concatenate([p.decal_colours for p in parts]),
                  np.concatenate([p.decal_owner + b for p, b in zip(parts, base)]))


def annotation_solids(anns: dict) -> Solids:
    """The frame's annotated boxes (ego frame), coloured by class; ids = index + 1."""
    boxes = np.asarray(anns["gt_boxes"], dtype=np.float64).reshape(-1, 7)
    names = [str(n) for n in anns["gt_names"]]
    colours = np.array([palette.CLASS_COLOURS.get(n, palette.UNKNOWN_CLASS) for n in names],
                       dtype=np.uint8).reshape(-1, 3)
    return Solids(box_corners(boxes), colours, np.arange(1, len(boxes) + 1, dtype=np.int64), np.zeros((0, 4, 3)),
                  np.zeros((0, 3), np.uint8), np.zeros(0, np.int64))


def face_shading(normals: np.ndarray, sun: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Brightness factor per face.  normals (N, 6, 3) unit, sun (3,) unit, distance (N,) m → (N, 6)"""
    lit = palette.AMBIENT + palette.DIFFUSE * np.maximum(normals @ sun, 0.0)
    depth = np.maximum(palette.DEPTH_FLOOR, np.exp(-distance / palette.DEPTH_SCALE))
    return lit * depth[:, None]
