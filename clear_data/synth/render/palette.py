"""Colours and light of the rendered world, as data (sRGB 0…255), so a look change is one edit here.

Object colours are per annotation class (``gt_names``), so a viewer — and the tests — can tell
what a box is from its colour alone; shading only scales a colour, it never shifts its hue.
"""

from __future__ import annotations

import numpy as np

SKY_ZENITH = (74, 128, 196)
SKY_HORIZON = (196, 214, 230)  # also the haze the ground fades into
GROUND = (112, 124, 96)  # verge beyond the mapped surfaces

ASPHALT = (74, 76, 80)
CARPARK = (92, 94, 98)
GENERIC_DRIVABLE = (118, 112, 100)
SIDEWALK = (168, 166, 158)
KERB = (204, 202, 194)

PAINT_WHITE = (232, 232, 226)
PAINT_YELLOW = (226, 184, 44)

CLASS_COLOURS = {
    "vehicle": (46, 98, 176),
    "bicycle": (214, 122, 28),
    "pedestrian": (196, 52, 64),
    "traffic_cone": (250, 104, 0),
    "barrier": (214, 206, 62),
    "czone_sign": (236, 150, 24),
    "generic_object": (128, 84, 164),
    "ego": (46, 98, 176),
}
UNKNOWN_CLASS = (150, 150, 150)

POLE = (88, 90, 92)
SIGNAL_HEAD = (34, 34, 30)
LAMP_LIT = {"red": (255, 44, 32), "amber": (255, 176, 0), "green": (40, 232, 96)}
LAMP_DARK = {"red": (70, 22, 20), "amber": (70, 54, 16), "green": (18, 62, 32)}

# lighting of solid faces: ambient + diffuse · max(0, n · sun), sun fixed in the map frame
SUN = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
AMBIENT, DIFFUSE = 0.6, 0.45
DEPTH_SCALE = 160.0  # m: a solid at distance d is darkened by exp(-d / DEPTH_SCALE) …
DEPTH_FLOOR = 0.45  # … but never below this factor
EDGE_SHADE = 0.7  # outline of a solid's face relative to its fill
FOG_DISTANCE = 260.0  # m: ground at distance d keeps exp(-d / FOG_DISTANCE) of its colour, the rest is haze


def rgb(colour) -> tuple[int, int, int]:
    return tuple(int(c) for c in colour)
