"""The ground surfaces of a synthetic map, in the order a painter lays them down.

All of them lie on the ground plane, and a camera above the ground sees a surface at height
h ≥ 0 only in front of what lies behind it, so a fixed order replaces depth sorting here:
off-road areas → road surface (roadblocks, intersections) → [markings, see markings.py] →
kerb faces → raised sidewalk tops. A sidewalk (KERB_HEIGHT up) is drawn last because it can
only hide ground behind it, never ground in front of it.
"""

from __future__ import annotations

import numpy as np

from clear_data.synth.records import SynthMap
from clear_data.synth.render import palette
from clear_data.synth.render.polygons import PolygonBuilder, spans, stations

KERB_HEIGHT = 0.15  # m: sidewalks are raised by this much
AREA_COLOURS = {"carpark_areas": palette.CARPARK, "generic_drivable_areas": palette.GENERIC_DRIVABLE}
KERB_REACH = 150.0  # m: kerb faces farther than this are thinner than a pixel row at 1080p


def add_roads(builder: PolygonBuilder, m: SynthMap) -> None:
    """Off-road drivable areas, then the carriageways and junction boxes in asphalt."""
    for area in m.areas:
        if area.layer in AREA_COLOURS:
            builder.add_shape(area.polygon, AREA_COLOURS[area.layer])
    for block in m.roadblocks:
        builder.add_shape(block.polygon, palette.ASPHALT)
    for intersection in m.intersections:
        builder.add_shape(intersection.polygon, palette.ASPHALT)


def add_sidewalks(builder: PolygonBuilder, m: SynthMap) -> None:
    """Kerb faces on the road side of every sidewalk strip, then the walkway tops (corners included)."""
    chains = {c.index: c for c in m.chains}
    for walk in m.sidewalks:
        chain = chains.get(walk.chain)
        if chain is None or walk.s1 - walk.s0 <= 0.0:
            continue
        side = -1.0 if walk.offset > 0 else 1.0  # toward the carriageway
        for a, b in spans(walk.s0, walk.s1):
            s = stations(a, b)
            edge = chain.ref.offset(np.full(len(s), walk.offset + side * chain.sidewalk / 2), s)  # (K, 2)
            ring = np.concatenate([np.column_stack([edge, np.zeros(len(s))]),
                                   np.column_stack([edge[::-1], np.full(len(s), KERB_HEIGHT)])])
            builder.add(ring, palette.KERB, reach=KERB_REACH)
    for area in m.areas:
        if area.layer == "walkways":
            builder.add_shape(area.polygon, palette.SIDEWALK, z=KERB_HEIGHT)
