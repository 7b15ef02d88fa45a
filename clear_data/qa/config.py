"""Thresholds that ground the QA answers: what counts as "in the path", "near", "ahead".

One frozen record so the job can digest it into every shard's marker: changing a threshold
changes the answers, so it redoes the shards. Distances are metres; the ego path is the expert
future (rear axle, current ego frame) prefixed by the origin and extended straight along its
last heading (``path_length_m`` in all), so "in the path" means where the ego is about to drive.

The prompt must be able to show what the questions ask about: its object radius reaches past the
farthest lead vehicle and road user a question can name (a lead's centre lies up to
``lead_horizon_m`` + the ego's front overhang + half its length away), and ``max_objects`` is
large enough that the nearest-first cut rarely drops one. A radius shorter than the horizons is
refused; with the earlier 50 m / 10 objects, 106 of the 239 scenes with a road user near the path
(1,512-scene synth world) listed none of them in their prompt, and no model could answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from clear_data.errors import ConfigError
from clear_data.geometry import EGO_FRONT_LENGTH


@dataclass(frozen=True)
class QaConfig:
    lead_half_width_m: float = 2.0  # a vehicle centre this close to the path is in the ego's lane
    lead_horizon_m: float = 60.0  # largest bumper-to-bumper gap reported as a lead vehicle
    vru_half_width_m: float = 5.0  # pedestrians / bicycles this close to the path are "near" it (sidewalks too)
    vru_horizon_m: float = 40.0  # … and at most this far ahead of the front bumper
    conflict_half_width_m: float = 3.0  # … and "in the path" (a candidate most influential object) this close
    junction_horizon_m: float = 80.0  # a route junction (and its signal) closer than this is "ahead"
    influential_horizon_m: float = 40.0  # the most influential object is the nearest hazard within it
    path_length_m: float = 120.0  # the ego path, extended straight past the expert future's end
    objects_radius_m: float = 70.0  # prompt: objects whose centre lies within this radius (covers the horizons above)
    max_objects: int = 32  # prompt: nearest objects listed (a 1,512-scene synth world has at most 43 within 70 m)
    lights_ahead_m: float = 80.0  # prompt: stop lines from lights_behind_m … lights_ahead_m in x
    lights_behind_m: float = 30.0
    lights_lateral_m: float = 20.0  # … and |y| below this
    lights_facing_rad: float = math.radians(60.0)  # … whose connector starts within this of the ego heading
    max_lights: int = 8
    turn_rad: float = 0.5  # a connector turning more than this is a left / right movement
    u_turn_rad: float = 2.5  # … more than this a U-turn

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"qa: {f.name} must be a positive finite number, got {value!r}")
        reach = max(self.lead_horizon_m, self.vru_horizon_m, self.influential_horizon_m) + EGO_FRONT_LENGTH
        if self.objects_radius_m < reach:
            raise ConfigError(f"qa: objects_radius_m {self.objects_radius_m} must reach the question horizons plus the "
                              f"front overhang ({reach:.1f} m), or the prompt cannot show what is asked about")
        for name in ("max_objects", "max_lights"):
            if not isinstance(getattr(self, name), int):
                raise ConfigError(f"qa: {name} must be an integer, got {getattr(self, name)!r}")
