"""Road paint as thin ground polygons: lane lines, stop lines, crosswalk stripes.

Painted as polygons in metres (not as screen-space lines), so a line narrows with distance and
foreshortens like real paint. Which line is which follows from the roadblock's lateral edges
(roads.py builds them): the edge at offset 0 is the centre line between the two directions,
the other outer edge is the kerb, the inner ones divide lanes of the same direction.

* centre line: solid, yellow in right-hand traffic (US), white in left-hand traffic (SG); each
  direction paints its own strip beside offset 0, which gives the double line;
* lane dividers: white dashes, DASH on / GAP off;
* kerb edge line: solid white just inside the carriageway;
* stop line: a white bar across the lane, just before the lane ends at the junction mouth;
* crosswalks: continental stripes (bars along the traffic direction) across the band.
"""

from __future__ import annotations

import numpy as np

from clear_data.synth.records import Roadblock, SynthMap
from clear_data.synth.render import palette
from clear_data.synth.render.polygons import PolygonBuilder, ribbon, spans, stations

LINE_WIDTH = 0.12  # m
CENTRE_GAP = 0.16  # m between the two strips of the centre line
EDGE_INSET = 0.2  # m from the kerb to the edge line
DASH, GAP = 3.0, 6.0  # m
STOP_BAR = (0.6, 0.1)  # m before the lane end: the stop bar spans [end − 0.6, end − 0.1]
STRIPE_PITCH, STRIPE_FILL = 1.0, 0.5  # m across the crosswalk, m of paint per pitch
REACH = 160.0  # m: paint farther from the camera is not drawn


def _edges(block: Roadblock) -> np.ndarray:
    """Lateral offsets of the roadblock's n + 1 lane boundaries, left to right.  → (n + 1,)"""
    return np.array([lane.edges[0] for lane in block.lanes] + [block.lanes[-1].edges[1]])


def add_lane_lines(builder: PolygonBuilder, m: SynthMap) -> None:
    centre_colour = palette.PAINT_WHITE if m.left_hand else palette.PAINT_YELLOW
    for block in m.roadblocks:
        edges = _edges(block)
        middle = (edges[0] + edges[-1]) / 2
        length = block.ref.length
        for k, e in enumerate(edges):
            inward = 1.0 if middle > e else -1.0
            if k in (0, len(edges) - 1):
                if abs(e) < 1e-6:
                    q0, colour = e + inward * CENTRE_GAP / 2, centre_colour
                else:
                    q0, colour = e + inward * EDGE_INSET, palette.PAINT_WHITE
                for a, b in spans(0.0, length):
                    builder.add(ribbon(block.ref, q0, q0 + inward * LINE_WIDTH, stations(a, b)), colour, reach=REACH)
                continue
            for s0 in np.arange(1.0, length - DASH - 1.0, DASH + GAP):
                builder.add(ribbon(block.ref, e - LINE_WIDTH / 2, e + LINE_WIDTH / 2, stations(s0, s0 + DASH)),
                            palette.PAINT_WHITE, reach=REACH)


def _quad_corners(polygon) -> np.ndarray | None:
    """The four corners (4, 2) of a rectangle-like ring written as [a@s0, a@s1, b@s1, b@s0]."""
    ring = np.asarray(polygon.exterior.coords)[:-1]
    return ring if len(ring) == 4 else None


def add_stop_lines(builder: PolygonBuilder, m: SynthMap) -> None:
    """Stop polygons span [end − 1.5, end + 0.4] along the lane (junctions.py); paint the bar inside."""
    band = 1.9
    f0, f1 = (1.5 - STOP_BAR[0]) / band, (1.5 - STOP_BAR[1]) / band
    for stop in m.stop_polygons:
        p = _quad_corners(stop.polygon)
        if p is None:
            continue
        a0, a1 = p[0] + f0 * (p[1] - p[0]), p[0] + f1 * (p[1] - p[0])
        b0, b1 = p[3] + f0 * (p[2] - p[3]), p[3] + f1 * (p[2] - p[3])
        builder.add(np.array([a0, a1, b1, b0]), palette.PAINT_WHITE, reach=REACH)


def add_crosswalks(builder: PolygonBuilder, m: SynthMap) -> None:
    """Crosswalk rings are [left@s0, left@s1, right@s1, right@s0] (junctions.py): bars run s0 → s1."""
    for crosswalk in m.crosswalks:
        p = _quad_corners(crosswalk.polygon)
        if p is None:
            builder.add_shape(crosswalk.polygon, palette.PAINT_WHITE, reach=REACH)
            continue
        across = float(np.hypot(*(p[3] - p[0])))
        n = max(1, int(round(across / STRIPE_PITCH)))
        half = STRIPE_FILL / (2 * across)  # fraction of the width
        for t in (np.arange(n) + 0.5) / n:
            t0, t1 = t - half, t + half
            builder.add(np.array([p[0] + t0 * (p[3] - p[0]), p[1] + t0 * (p[2] - p[1]),
                                  p[1] + t1 * (p[2] - p[1]), p[0] + t1 * (p[3] - p[0])]),
                        palette.PAINT_WHITE, reach=REACH)
