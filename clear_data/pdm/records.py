"""Typed records the PDM stages pass around. Arrays are float64 unless noted; shapes in comments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clear_data.errors import ShapeError
from clear_data.geometry import box_corners


@dataclass(frozen=True)
class EgoState:
    """Initial ego state (iteration 0) as nuPlan's ``EgoState.build_from_rear_axle`` holds it."""

    rear_axle: np.ndarray  # (3,) global x, y, heading
    velocity: np.ndarray  # (2,) rear-axle frame (vx, vy); float32 values widened
    acceleration: np.ndarray  # (2,) rear-axle frame (ax, ay)
    time_us: int

    def __post_init__(self) -> None:
        for name, n in (("rear_axle", 3), ("velocity", 2), ("acceleration", 2)):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (n,) or not np.isfinite(value).all():
                raise ShapeError(f"EgoState.{name}: expected finite ({n},), got {value.shape}")
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Observation:
    """Boxes of the tracked objects at T time steps (0.1 s apart unless ``step_s`` says otherwise).

    ``unique_*`` fields describe each token's first appearance (nuPlan ``unique_objects``): they
    give type, stopped-ness and heading to the collision and TTC classifiers at every later time.
    Red lights are separate polygons with their own presence mask; NC and TTC skip them.
    """

    tokens: np.ndarray  # (A,) str track tokens
    present: np.ndarray  # (T, A) bool
    x: np.ndarray  # (T, A) box centre (NaN where absent)
    y: np.ndarray  # (T, A)
    heading: np.ndarray  # (T, A)
    length: np.ndarray  # (A,)
    width: np.ndarray  # (A,)
    is_agent: np.ndarray  # (A,) bool: vehicle, pedestrian, bicycle, ego
    category: np.ndarray  # (A,) str gt_names class
    unique_heading: np.ndarray  # (A,)
    unique_speed: np.ndarray  # (A,) |velocity| at first appearance, 0 for static objects
    red_light_tokens: np.ndarray  # (R,) str "red_light_<connector id>"
    red_light_polygons: np.ndarray  # (R,) shapely Polygon
    red_light_present: np.ndarray  # (T, R) bool
    step_s: float = 0.1
    # (T, A, 4, 2) the official polygons' corners where they are not box_corners(x, y, heading):
    # PDM-Closed's forecast translates the t = 0 corners instead of re-rotating moved centres
    polygon_corners: np.ndarray | None = None

    def __post_init__(self) -> None:
        T, A = np.shape(self.present)
        for name in ("x", "y", "heading"):
            if np.shape(getattr(self, name)) != (T, A):
                raise ShapeError(f"Observation.{name}: expected ({T}, {A}), got {np.shape(getattr(self, name))}")
        for name in ("tokens", "length", "width", "is_agent", "category", "unique_heading", "unique_speed"):
            if len(getattr(self, name)) != A:
                raise ShapeError(f"Observation.{name}: expected {A} entries, got {len(getattr(self, name))}")
        if np.shape(self.red_light_present) != (T, len(self.red_light_tokens)):
            raise ShapeError("Observation.red_light_present: expected (T, R)")

    @property
    def num_steps(self) -> int:
        return self.present.shape[0]

    def corners(self) -> np.ndarray:
        """(T, A, 4, 2) box corners FL, RL, RR, FR (NaN where absent)."""
        if self.polygon_corners is not None:
            return self.polygon_corners
        return box_corners(np.stack([self.x, self.y, self.heading], axis=-1), self.length / 2.0, self.width / 2.0)


@dataclass(frozen=True)
class DrivableMap:
    """PDM drivable-area map around the initial ego centre (pdm_occupancy_map.PDMDrivableMap)."""

    tokens: np.ndarray  # (P,) str map-object ids
    types: np.ndarray  # (P,) int64 SemanticMapLayer (config.ROADBLOCK, LANE, LANE_CONNECTOR, INTERSECTION, CARPARK_AREA)
    polygons: np.ndarray  # (P,) shapely Polygon

    def __post_init__(self) -> None:
        if not (len(self.tokens) == len(self.types) == len(self.polygons)):
            raise ShapeError("DrivableMap: tokens, types and polygons differ in length")


@dataclass(frozen=True)
class SceneInputs:
    """One scene window: n = h + f frames; iteration i is frame h-1+i. Boxes are global."""

    token: str
    log_name: str
    map_location: str
    num_history_frames: int
    frame_tokens: np.ndarray  # (n,) str
    timestamp_us: np.ndarray  # (n,) int64
    ego_pose: np.ndarray  # (n, 3) global rear axle
    ego_velocity: np.ndarray  # (n, 2) float32 values as float64
    ego_acceleration: np.ndarray  # (n, 2)
    route: list[str]  # roadblock_ids of the current frame
    ann_frame: np.ndarray  # (A,) int64 window frame index
    ann_track: np.ndarray  # (A,) str
    ann_category: np.ndarray  # (A,) str
    ann_is_agent: np.ndarray  # (A,) bool
    ann_pose: np.ndarray  # (A, 3) global x, y, heading
    ann_size: np.ndarray  # (A, 3) length, width, height
    ann_velocity: np.ndarray  # (A, 2) global vx, vy
    traffic_lights: list[list[tuple[str, bool]]]  # per window frame
    future_poses: np.ndarray  # (8, 3) expert future, ego frame

    def iteration(self, i: int) -> int:
        """Window frame index of iteration i (0 = current frame)."""
        return self.num_history_frames - 1 + i

    def ego_state(self, i: int = 0) -> EgoState:
        f = self.iteration(i)
        return EgoState(self.ego_pose[f], self.ego_velocity[f], self.ego_acceleration[f], int(self.timestamp_us[f]))

    def annotations(self, i: int) -> np.ndarray:
        """Rows of the annotations of iteration i, in log order."""
        return np.flatnonzero(self.ann_frame == self.iteration(i))
