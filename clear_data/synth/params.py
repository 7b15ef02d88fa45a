"""Knobs of the synthetic world and the per-location constants of the nuPlan maps.

Everything numeric the generator draws from lives here, so a world is fully described by
``(SynthParams, seed)``. Units in the comments.
"""

from __future__ import annotations

from dataclasses import dataclass

MAP_VERSION = "nuplan-maps-v1.0"


@dataclass(frozen=True)
class Location:
    name: str
    version: str  # nuPlan map version folder (the docstring examples of GPKGMapsDB)
    epsg: int  # UTM zone of the location: the CRS of the GeoPackage and of the logs
    origin: tuple[float, float]  # (easting, northing) of the synthetic network, metres
    left_hand: bool  # Singapore drives on the left


LOCATIONS = (
    Location("us-nv-las-vegas-strip", "9.15.1915", 32611, (664_000.0, 3_997_000.0), False),
    Location("us-ma-boston", "9.12.1817", 32619, (331_000.0, 4_689_000.0), False),
    Location("us-pa-pittsburgh-hazelwood", "9.17.1937", 32617, (587_000.0, 4_475_000.0), False),
    Location("sg-one-north", "9.17.1964", 32648, (365_000.0, 143_000.0), True),
)

# nuPlan StopLineType / turn types / boundary types as written in the GeoPackage columns
STOP_TRAFFIC_LIGHT = 2
TURN_STRAIGHT, TURN_LEFT, TURN_RIGHT = 0, 1, 2
BOUNDARY_DIVIDER, BOUNDARY_EDGE = 1, 2


@dataclass(frozen=True)
class SynthParams:
    # network (metres)
    grid_x: tuple[int, int] = (3, 4)  # nodes along x, inclusive range
    grid_y: tuple[int, int] = (3, 3)
    spacing: tuple[float, float] = (170.0, 230.0)
    node_jitter: float = 12.0
    drop_edge_p: float = 0.15  # interior edges removed (T-junctions, bends)
    wiggle_p: float = 0.4  # edges given a lateral mid-point offset (gentle S-curves)
    wiggle: tuple[float, float] = (8.0, 20.0)
    bend_tangent: float = 75.0  # tangent length of a 90° bend; R_min ≈ 0.73 × this
    lanes_p: tuple[float, float, float] = (0.3, 0.5, 0.2)  # P(1, 2, 3 lanes) per direction
    lane_width: tuple[float, float] = (3.2, 3.8)
    shoulder: tuple[float, float] = (0.5, 1.0)  # extra width of the kerb lane
    sidewalk_width: tuple[float, float] = (2.5, 3.5)
    corner_margin: float = 7.0  # mouth distance beyond the widest crossing road
    crosswalk: tuple[float, float] = (1.0, 4.5)  # crosswalk band, metres inside the mouth
    speed_limits_us: tuple[float, ...] = (11.18, 13.41, 15.65, 17.88)  # 25 … 40 mph
    speed_limits_sg: tuple[float, ...] = (13.89, 16.67)  # 50, 60 km/h
    missing_speed_limit_p: float = 0.1  # connectors with a NULL speed limit
    # signals (seconds)
    green_straight: tuple[float, float] = (14.0, 24.0)
    green_far_turn: tuple[float, float] = (7.0, 11.0)
    amber: float = 4.0
    all_red: float = 1.5
    # simulation
    dt: float = 0.1  # s
    warmup_s: float = 6.0
    frame_steps: int = 5  # sim steps per 2 Hz frame
    annotation_radius: float = 80.0  # m, objects farther from the ego are not annotated
    vehicles: tuple[int, int] = (14, 32)
    cyclists: tuple[int, int] = (1, 3)
    pedestrians: tuple[int, int] = (8, 20)
    static_objects: tuple[int, int] = (3, 8)
    obstacle_p: float = 0.35  # a stopped vehicle + cones blocking a kerb lane near the ego route
    lead_p: float = 0.6  # a vehicle placed ahead of the ego in its lane
    spawn_radius: float = 70.0  # m around the ego corridor
    corridor_speed: float = 14.0  # m/s: the corridor is the route the ego can cover in the log
    # the ego's drive: what a log shows (turns, lane changes, few long waits)
    ego_speed_factor: tuple[float, float] = (0.95, 1.05)  # wanted fraction of the speed limit
    ego_lat_acc: float = 1.5  # m/s² allowed in bends and turns
    ego_moves: tuple[float, float, float] = (0.1, 0.45, 0.45)  # P(straight, near turn, far turn) at a junction
    ego_arrival: tuple[float, float] = (0.5, 10.0)  # s into the log the ego is placed to reach its first junction
    ego_lc_start: tuple[float, float] = (80.0, 120.0)  # m before a junction the ego moves to the lane its turn needs
    ego_lc_story_p: float = 0.35  # multi-lane road, first turn from another lane: start next to it, change in the log
    ego_lc_time: tuple[float, float] = (0.5, 3.0)  # s into the log that lane change is placed to start …
    ego_lc_story_start: tuple[float, float] = (60.0, 85.0)  # … this many m before the junction (the turn follows)
    ego_overtake_p: float = 0.25  # other multi-lane starts: a slow vehicle ahead that the ego passes
    ego_overtake_gap: tuple[float, float] = (70.0, 95.0)  # m ahead of the ego it starts
    slow_lead_factor: tuple[float, float] = (0.35, 0.5)  # of the speed limit
    ego_wait_every: int = 8  # one log in this many shows the ego waiting at a red light throughout (0: none)
    ego_wait_red: float = 32.0  # s, the least red of the movement it waits for (longer than a log + warm-up)
    ego_wait_green: tuple[float, float] = (1.0, 4.0)  # s after the log's last frame its light turns green
    ego_red_p: float = 0.2  # a junction of the ego's route meets it on red (else on green)
    ego_red_window: tuple[float, float] = (2.0, 4.0)  # s after the log start / before its end such a stop may fall
    ego_red_wait: tuple[float, float] = (2.0, 7.0)  # s of red left when the ego would reach the stop line
    ego_green_entry: tuple[float, float] = (4.0, 0.45)  # ego timed to arrive this many s / at most this fraction
    # of the green after it starts: the queue ahead has gone, and a few seconds of delay behind slower traffic still
    # find green
