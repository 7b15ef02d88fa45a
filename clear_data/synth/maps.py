"""One location's synthetic map: network → roads → junctions → areas, in local metres.

The UTM origin of the location is added only when the map and the logs are written, so all
geometry work happens in small, well-conditioned coordinates.
"""

from __future__ import annotations

import numpy as np

from clear_data.synth.areas import build_areas
from clear_data.synth.junctions import build_junction
from clear_data.synth.network import build_network
from clear_data.synth.params import Location, SynthParams
from clear_data.synth.records import FidCounter, SynthMap
from clear_data.synth.roads import build_roads

FID_BLOCK = 1_000_000  # fids of location k start at (k + 1) · FID_BLOCK: unique across all maps


def build_map(location: Location, index: int, rng: np.random.Generator, params: SynthParams) -> SynthMap:
    fid = FidCounter((index + 1) * FID_BLOCK)
    net = build_network(rng, params, location.left_hand)
    roadblocks, boundaries, areas, sidewalks = build_roads(net, fid)
    connectors, block_connectors, intersections, stops, crosswalks = [], [], [], [], []
    for j in range(len(net.junctions)):
        intersections.append(build_junction(net, j, roadblocks, rng, params, fid, boundaries, crosswalks, stops,
                                            connectors, block_connectors))
    more_areas, sidewalks, carparks = build_areas(net, sidewalks, rng, fid)
    base = len(areas)
    carparks = [type(c)(c.area + base, c.slots, c.aisle, c.frontage) for c in carparks]
    return SynthMap(
        location=location.name, epsg=location.epsg, version=location.version, left_hand=location.left_hand,
        origin=np.array(location.origin, dtype=np.float64), roadblocks=tuple(roadblocks), connectors=tuple(connectors),
        roadblock_connectors=tuple(block_connectors), intersections=tuple(intersections), stop_polygons=tuple(stops),
        crosswalks=tuple(crosswalks), boundaries=tuple(boundaries), areas=tuple(areas + more_areas),
        sidewalks=tuple(sidewalks), carparks=tuple(carparks), chains=net.chains,
    )
