"""Filling clipped, projected polygons into the image (Pillow does the scanline fill in C).

Everything arrives here in camera coordinates. Per batch: classify against the frustum (clip.py),
drop what is wholly outside it, clip what reaches behind the near plane (one by one) and project.
Ground polygons are clipped at the near plane only: Pillow fills polygons with vertices far
outside the image exactly (its edges are clipped to the image rows internally), so the side
planes serve only to drop what is out of view. Solids are small and clipped to all five planes.
Pillow rounds vertices to pixel centres at integers, so continuous pixel coordinates (pixel i
covers [i, i + 1)) are shifted by −½ before filling. An optional id image records, per pixel,
which solid was painted last there (annotation index + 1; 0 = ground or sky) — the tests use it.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from clear_data.synth.render import palette
from clear_data.synth.render.camera import NEAR, CameraModel
from clear_data.synth.render.clip import classify, clip_polygon
from clear_data.synth.render.polygons import PolygonSet
from clear_data.synth.render.solids import FACES, Solids, face_shading


class Canvas:
    """An RGB image being painted, and optionally its id image (Pillow mode "I", int32)."""

    def __init__(self, image: Image.Image, with_ids: bool = False):
        self.image = image
        self.draw = ImageDraw.Draw(image)
        self.ids = Image.new("I", image.size, 0) if with_ids else None
        self.id_draw = ImageDraw.Draw(self.ids) if with_ids else None

    def fill(self, pixels: np.ndarray, colour: tuple, outline: tuple | None = None, ident: int | None = None) -> None:
        """Fill a polygon given in continuous pixel coordinates (K, 2)."""
        xy = (pixels - 0.5).ravel().tolist()
        self.draw.polygon(xy, fill=colour, outline=outline)
        if self.id_draw is not None and ident is not None:
            self.id_draw.polygon(xy, fill=int(ident), outline=int(ident) if outline is not None else None)


def fill_polygon_set(canvas: Canvas, camera: CameraModel, polygons: PolygonSet) -> int:
    """Draw the (map-local) polygons within reach in order; returns how many were drawn."""
    if not len(polygons):
        return 0
    local_to_cam = camera.local_to_cam
    position = camera.position_local  # (3,)
    forward = local_to_cam[2, :3]  # camera z axis in map coordinates
    rel = polygons.centres - position[:2]  # (P, 2)
    near = np.hypot(rel[:, 0], rel[:, 1]) - polygons.radii  # (P,) distance of the closest point
    # upper bound of camera depth over each polygon's bounding cylinder: ≤ NEAR means wholly behind the near plane
    depth = rel @ forward[:2] + polygons.radii * np.hypot(*forward[:2]) \
        + np.max(forward[2] * (polygons.heights - position[2]), axis=1)  # (P,)
    candidates = np.flatnonzero((near <= polygons.reach) & (depth >= NEAR))
    if not len(candidates):
        return 0
    local, offsets = polygons.take(candidates)
    verts = local @ local_to_cam[:3, :3].T + local_to_cam[:3, 3]  # (V', 3) camera frame
    planes = camera.clip_planes()
    crossing, outside = classify(verts, offsets, planes[:1])  # crossing: in front of the near plane …
    _, outside_side = classify(verts, offsets, planes[1:])
    crossing, outside = ~crossing, outside | outside_side  # … now: reaching behind it; wholly out of view
    z = np.where(verts[:, 2] > 0.0, verts[:, 2], 1.0)
    pixels = camera.project(np.column_stack([verts[:, :2], z]))  # (V', 2), valid where not crossing
    colours = polygons.colours[candidates]
    drawn = 0
    for p in np.flatnonzero(~outside).tolist():
        a, b = offsets[p], offsets[p + 1]
        if crossing[p]:
            clipped = clip_polygon(verts[a:b], planes[:1])
            if not len(clipped):
                continue
            pts = camera.project(clipped)
        else:
            pts = pixels[a:b]
        canvas.fill(pts, tuple(colours[p].tolist()))
        drawn += 1
    return drawn


def draw_solids(canvas: Canvas, camera: CameraModel, solids: Solids, sun: np.ndarray) -> int:
    """Painter's algorithm over camera-frame solids: far to near by centre distance, each box's
    camera-facing faces (no sorting needed within a convex box), then its decals. Returns faces drawn."""
    if not len(solids):
        return 0
    planes = camera.clip_planes()
    centres = solids.corners.mean(axis=1)  # (N, 3)
    distance = np.linalg.norm(centres, axis=1)  # (N,)
    quads = solids.corners[:, FACES]  # (N, 6, 4, 3)
    face_centres = quads.mean(axis=2)  # (N, 6, 3)
    normals = face_centres - centres[:, None]  # (N, 6, 3) outward, along the face normal
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    facing = np.einsum("nfk,nfk->nf", normals, face_centres) < 0.0  # (N, 6) outward normal points at the camera
    shade = face_shading(normals, sun, distance)  # (N, 6)
    fills = np.clip(np.rint(solids.colours[:, None, :] * shade[..., None]), 0, 255).astype(np.uint8)  # (N, 6, 3)
    edges = np.rint(fills * palette.EDGE_SHADE).astype(np.uint8)
    n = len(solids)
    flat = quads.reshape(-1, 3)
    inside, outside = classify(flat, np.arange(0, 4 * 6 * n + 1, 4), planes)
    inside, outside = inside.reshape(n, 6), outside.reshape(n, 6)

    decal_facing, decal_inside, decal_outside = _decal_state(solids, planes)
    decals_of: dict[int, list[int]] = {}
    for m, owner in enumerate(solids.decal_owner.tolist()):
        decals_of.setdefault(owner, []).append(m)

    drawn = 0
    for i in np.argsort(-distance, kind="stable").tolist():
        ident = int(solids.ids[i])
        for f in np.flatnonzero(facing[i] & ~outside[i]).tolist():
            quad = quads[i, f]
            if not inside[i, f]:
                quad = clip_polygon(quad, planes)
                if not len(quad):
                    continue
            canvas.fill(camera.project(quad), tuple(fills[i, f].tolist()), tuple(edges[i, f].tolist()), ident)
            drawn += 1
        for m in decals_of.get(i, ()):
            if not decal_facing[m] or decal_outside[m]:
                continue
            quad = solids.decals[m]
            if not decal_inside[m]:
                quad = clip_polygon(quad, planes)
                if not len(quad):
                    continue
            canvas.fill(camera.project(quad), tuple(solids.decal_colours[m].tolist()), ident=ident)
    return drawn


def _decal_state(solids: Solids, planes: np.ndarray):
    """Per decal: faces the camera, wholly inside, wholly outside the frustum.  → (M,), (M,), (M,)"""
    m = len(solids.decals)
    if not m:
        empty = np.zeros(0, dtype=bool)
        return empty, empty, empty
    d = solids.decals
    centre = d.mean(axis=1)  # (M, 3)
    normal = np.cross(d[:, 1] - d[:, 0], d[:, 2] - d[:, 1])  # (M, 3), sign fixed below
    owner_centre = solids.corners[solids.decal_owner].mean(axis=1)
    normal *= np.where(np.einsum("mk,mk->m", normal, centre - owner_centre) < 0, -1.0, 1.0)[:, None]  # outward
    facing = np.einsum("mk,mk->m", normal, centre) < 0.0
    inside, outside = classify(d.reshape(-1, 3), np.arange(0, 4 * m + 1, 4), planes)
    return facing, inside, outside
