"""Every constant of the scorer, the simulation and PDM-Closed (NAVSIM devkit ``evaluate/pdm_score.py``, ``pdm_scorer.py``, PDM-Closed)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class VehicleConfig:
    """Chrysler Pacifica, nuPlan's ego vehicle (rear axle is the reference point)."""

    width: float = 2.297
    front_length: float = 4.049
    rear_length: float = 1.127
    wheel_base: float = 3.089
    rear_axle_to_center: float = 1.461

    @property
    def length(self) -> float:
        return self.front_length + self.rear_length

    @property
    def half_length(self) -> float:
        return self.length / 2.0

    @property
    def half_width(self) -> float:
        return self.width / 2.0


@dataclass(frozen=True)
class SimulationConfig:
    """10 Hz resampling, BatchLQRTracker and kinematic bicycle of the devkit."""

    num_poses: int = 40
    interval_length: float = 0.1
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    tracking_horizon: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_proportional_gain: float = 0.5
    stopping_velocity: float = 0.2
    max_steering_angle: float = 1.0471975511965976  # pi / 3
    accel_time_constant: float = 0.2
    steering_angle_time_constant: float = 0.05

    @property
    def horizon_s(self) -> float:
        return self.num_poses * self.interval_length


@dataclass(frozen=True)
class ComfortConfig:
    """Strict comfort bounds and the two-frame extended-comfort RMS limits.

    Defaults are navsim v2 (HEAD): acceleration window 8 and jerk window 15 on centre-shifted
    accelerations. ``None`` windows span the whole signal; :data:`PDMS_V1_COMFORT` is v1.1's.
    """

    max_abs_mag_jerk: float = 8.37
    max_abs_lat_accel: float = 4.89
    max_lon_accel: float = 2.40
    min_lon_accel: float = -4.05
    max_abs_yaw_accel: float = 1.93
    max_abs_lon_jerk: float = 4.13
    max_abs_yaw_rate: float = 0.95
    accel_window: int | None = 8
    jerk_window: int | None = 15
    shift_to_center: bool = True
    yaw_window: int = 5  # the devkit never forwards window_length to the yaw filters
    decimals: int = 8
    ec_acceleration: float = 0.7
    ec_jerk: float = 0.5
    ec_yaw_rate: float = 0.1
    ec_yaw_accel: float = 0.1


# navsim v1.1 (PDMS): SG windows span the whole 41-state signal, rear-axle accelerations
# (navsim ``pdm_comfort_metrics.py``); the yaw windows stay 5 in both versions.
PDMS_V1_COMFORT = ComfortConfig(accel_window=None, jerk_window=None, shift_to_center=False)


@dataclass(frozen=True)
class MetricConfig:
    """Thresholds and weights of the PDM scorer (navsim v2 HEAD unless marked)."""

    collision_stopped_speed: float = 5e-2
    ttc_stopped_speed: float = 5e-3
    ttc_horizon_s: float = 1.0
    ttc_step: int = 3
    ahead_angle_deg: float = 30.0
    behind_angle_deg: float = 150.0
    driving_direction_horizon_s: float = 1.0
    driving_direction_compliance: float = 2.0
    driving_direction_violation: float = 6.0
    ddc_exclude_intersections: bool = True
    progress_distance_threshold: float = 5.0
    lane_keeping_deviation: float = 0.5
    lane_keeping_window_s: float = 2.0
    static_collision_score: float = 0.5
    # EPDMS weights: EP, TTC, LK, HC, EC; PDMS v1.1 weights: EP, TTC, C.
    epdms_weights: tuple[float, float, float, float, float] = (5.0, 5.0, 2.0, 2.0, 2.0)
    pdms_weights: tuple[float, float, float] = (5.0, 5.0, 2.0)
    human_penalty_filter: bool = True
    ec_max_gap_s: float = 0.55


@dataclass(frozen=True)
class PDMClosedConfig:
    """PDM-Closed: IDM policies along the centerline and two lateral offsets."""

    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_velocity: float = 15.0
    min_gap_to_lead_agent: float = 1.0
    headway_time: float = 1.5
    accel_max: float = 1.5
    decel_max: float = 3.0
    acceleration_exponent: float = 10.0
    lateral_offsets: tuple[float, ...] = (-1.0, 1.0)
    map_radius: float = 100.0
    trajectory_poses: int = 50
    leading_agent_update_rate: int = 2
    observation_sample_res: int = 2
    search_depth: int = 30


@dataclass(frozen=True)
class ScoringConfig:
    """Everything the scorer needs; defaults reproduce the official navsim v2 one-stage EPDMS."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    comfort: ComfortConfig = field(default_factory=ComfortConfig)
    # Comfort C of PDMS v1.1; set to ``ComfortConfig()`` to score C with the v2 filters.
    pdms_comfort: ComfortConfig = PDMS_V1_COMFORT
    # PDMS v1.1's log-replay observation spans 5 s (51 maps at 10 Hz), so its TTC checks every
    # step 0..40 (projected up to step 49); v2's 4 s observation stops TTC at step 31. Needs
    # horizon / trajectory_interval future frames (navtest's 10).
    pdms_observation_horizon_s: float = 5.0
    metrics: MetricConfig = field(default_factory=MetricConfig)
    pdm_closed: PDMClosedConfig = field(default_factory=PDMClosedConfig)
    trajectory_poses: int = 8
    trajectory_interval: float = 0.5
    num_history_frames: int = 4
    history_horizon_s: float = 1.5
