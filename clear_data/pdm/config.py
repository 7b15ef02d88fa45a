"""Every constant of the NAVSIM PDM score, as frozen dataclasses. Presets are data, not code paths.

Values from ../shared/spec/pdm-score-v1.md §0 (v1.1) and epdms-v2.md §4 (v2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# State array columns (pdm_enums.StateIndex): (N, T, 11)
X, Y, HEADING, VX, VY, AX, AY, STEERING, STEERING_RATE, ANGULAR_VEL, ANGULAR_ACCEL = range(11)
STATE_SIZE = 11

# nuPlan SemanticMapLayer values used as drivable-map polygon types
LANE, INTERSECTION, LANE_CONNECTOR, CARPARK_AREA, ROADBLOCK, ROADBLOCK_CONNECTOR = 0, 1, 11, 15, 17, 18


@dataclass(frozen=True)
class Sampling:
    num_poses: int
    interval_s: float

    @property
    def horizon_s(self) -> float:
        return self.num_poses * self.interval_s


PROPOSAL_SAMPLING = Sampling(40, 0.1)  # 41 states, 0 … 4 s
PDM_CLOSED_SAMPLING = Sampling(50, 0.1)  # 51 states, 0 … 5 s
CANDIDATE_SAMPLING = Sampling(8, 0.5)


@dataclass(frozen=True)
class ScorerConfig:
    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfort_weight: float = 2.0  # v1 only
    driving_direction_weight: float = 0.0  # v1: reported, weight 0, not multiplicative
    lane_keeping_weight: float = 2.0  # v2
    history_comfort_weight: float = 2.0  # v2
    two_frame_extended_comfort_weight: float = 2.0  # v2
    driving_direction_horizon_s: float = 1.0
    driving_direction_compliance_threshold_m: float = 2.0
    driving_direction_violation_threshold_m: float = 6.0
    stopped_speed_threshold_mps: float = 5e-3
    future_collision_horizon_window_s: float = 1.0
    progress_distance_threshold_m: float = 5.0
    lane_keeping_deviation_limit_m: float = 0.5  # v2
    lane_keeping_horizon_window_s: float = 2.0  # v2
    human_penalty_filter: bool = True  # v2


@dataclass(frozen=True)
class IdmConfig:
    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_velocity_mps: float = 15.0
    min_gap_to_lead_agent_m: float = 1.0
    headway_time_s: float = 1.5
    accel_max_mps2: float = 1.5
    decel_max_mps2: float = 3.0
    exponent: float = 10.0
    lateral_offsets_m: tuple[float, ...] = (-1.0, 1.0)
    map_radius_m: float = 100.0


@dataclass(frozen=True)
class PdmConfig:
    """The constants of one NAVSIM version (a preset of ``clear_data.pdm.versions``)."""

    scorer: ScorerConfig = field(default_factory=ScorerConfig)
    idm: IdmConfig = field(default_factory=IdmConfig)
    proposal_sampling: Sampling = PROPOSAL_SAMPLING
    observation_horizon_steps: int = 50  # v1: 51 GT maps (0 … 5 s); v2: 40


NAVSIM_V1 = PdmConfig()
NAVSIM_V2 = PdmConfig(observation_horizon_steps=40)
