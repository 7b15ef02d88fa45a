"""Typed records of one synthetic map: the nuPlan objects plus what the simulators need.

Every object carries its GeoPackage fid (unique across all layers of all locations). Lateral
offsets are metres to the left of the owning reference line, stations metres along it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import shapely

from clear_data.synth.curves import RefLine


class FidCounter:
    """Hands out fids in creation order, so the same world always gets the same ids."""

    def __init__(self, start: int):
        self._it = itertools.count(start)

    def __call__(self) -> int:
        return next(self._it)


@dataclass(frozen=True)
class Boundary:
    fid: int
    kind: int  # boundary_type_fid
    line: np.ndarray  # (K, 2)


@dataclass(frozen=True)
class Lane:
    fid: int
    roadblock: int  # fid of the parent lane group
    index: int  # from the left in driving direction
    offset: float  # lateral offset of the driving line (baseline) on the roadblock reference line
    width: float
    edges: tuple[float, float]  # lateral offsets of its left and right boundaries (the kerb lane's shoulder included)
    speed_limit: float
    left_boundary: int
    right_boundary: int
    baseline_fid: int
    polygon: shapely.Polygon


@dataclass(frozen=True)
class Roadblock:
    fid: int
    chain: int
    forward: bool  # drives along the chain centreline
    ref: RefLine  # reference line in driving direction (the chain centreline or its reverse)
    lanes: tuple[Lane, ...]
    left_edge: float  # lateral offsets of the roadblock edges on ref
    right_edge: float
    start_junction: int
    end_junction: int
    speed_limit: float
    polygon: shapely.Polygon

    @property
    def offsets(self) -> np.ndarray:
        return np.array([lane.offset for lane in self.lanes])


@dataclass(frozen=True)
class Crossing:
    """Where a connector's swept path crosses a crosswalk (stations on the connector)."""

    crosswalk: int  # index into SynthMap.crosswalks
    s_in: float
    s_out: float


@dataclass(frozen=True)
class Connector:
    fid: int
    roadblock_connector: int
    junction: int
    intersection: int  # fid
    from_block: int  # index into SynthMap.roadblocks
    to_block: int
    from_index: int  # lane index in from_block
    to_index: int
    turn: int  # TURN_STRAIGHT | TURN_LEFT | TURN_RIGHT
    far_turn: bool  # crosses oncoming traffic (left in right-hand traffic)
    phase: int  # signal phase of its junction
    ref: RefLine
    width: float
    speed_limit: float  # NaN = NULL in the map
    stop_polygon: int  # fid
    left_boundary: int
    right_boundary: int
    baseline_fid: int
    polygon_fid: int
    polygon: shapely.Polygon
    crossings: tuple[Crossing, ...] = ()


@dataclass(frozen=True)
class RoadblockConnector:
    fid: int
    from_block: int  # index into SynthMap.roadblocks
    to_block: int
    intersection: int  # fid
    polygon: shapely.Polygon


@dataclass(frozen=True)
class Signal:
    """Fixed-time plan of one junction; times in seconds within the cycle."""

    cycle: float
    offset: float
    start: np.ndarray  # (P,) phase start
    green_end: np.ndarray  # (P,)
    amber_end: np.ndarray  # (P,)


@dataclass(frozen=True)
class Intersection:
    fid: int
    junction: int
    polygon: shapely.Polygon
    signal: Signal


@dataclass(frozen=True)
class StopPolygon:
    fid: int
    lane: int  # fid
    polygon: shapely.Polygon


@dataclass(frozen=True)
class Crosswalk:
    fid: int
    junction: int
    walk_phase: int  # phase of its junction during which pedestrians may cross
    polygon: shapely.Polygon
    ends: np.ndarray  # (2, 2) walking-line ends: on the right, then on the left of the chain centreline
    chain: int  # the arm it crosses
    at_start: bool  # … at the start of that chain's centreline
    station: float  # station of the walking line on the chain centreline


@dataclass(frozen=True)
class Sidewalk:
    """A strip beside a road: pedestrians walk its centre line (station along the chain)."""

    chain: int
    left: bool  # left of the chain centreline
    offset: float  # lateral offset of the walking line
    s0: float
    s1: float


@dataclass(frozen=True)
class Area:
    fid: int
    layer: str  # walkways | carpark_areas | generic_drivable_areas | road_segments
    polygon: shapely.Polygon


@dataclass(frozen=True)
class Carpark:
    area: int  # index into SynthMap.areas
    slots: np.ndarray  # (S, 3) parking poses (x, y, heading)
    aisle: np.ndarray  # (2, 2) a walking line through the carpark
    frontage: np.ndarray  # (2, 2) a line 1 m inside its edge along the road


@dataclass(frozen=True)
class SynthMap:
    location: str
    epsg: int
    version: str
    left_hand: bool
    origin: np.ndarray  # (2,) added to every local coordinate
    roadblocks: tuple[Roadblock, ...]
    connectors: tuple[Connector, ...]
    roadblock_connectors: tuple[RoadblockConnector, ...]
    intersections: tuple[Intersection, ...]
    stop_polygons: tuple[StopPolygon, ...]
    crosswalks: tuple[Crosswalk, ...]
    boundaries: tuple[Boundary, ...]
    areas: tuple[Area, ...]
    sidewalks: tuple[Sidewalk, ...]
    carparks: tuple[Carpark, ...]
    chains: tuple = field(default=())  # network.Chain, for sidewalk geometry
