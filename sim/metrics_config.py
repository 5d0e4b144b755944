"""Every constant of nuPlan's closed-loop score (nuplan-devkit v1.2), the devkit's values as defaults.

Paths are relative to ``nuplan/planning/`` of the devkit: the metric parameters are those of
``script/config/common/simulation_metric/{low_level,high_level}/*.yaml`` (the set listed by
``simulation_closed_loop_reactive_agents.yaml``; the non-reactive challenge uses the same), the
weights and multipliers those of ``script/config/simulation/metric_aggregator/
closed_loop_{non,}reactive_agents_weighted_average.yaml``; constants the devkit hard-codes name
their source file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from artemis.world.scoring.config import ComfortConfig, VehicleConfig

#: The aggregator's multipliers (``multiple_metrics``), in the yaml's order.
MULTIPLIERS = (
    "no_ego_at_fault_collisions",
    "drivable_area_compliance",
    "ego_is_making_progress",
    "driving_direction_compliance",
)
#: The metrics of the weighted average (``metric_weights``), in the yaml's order.
WEIGHTED = (
    "ego_progress_along_expert_route",
    "time_to_collision_within_bound",
    "speed_limit_compliance",
    "ego_is_comfortable",
)


@dataclass(frozen=True)
class CLSConfig:
    """nuPlan's closed-loop metrics and their aggregation.

    ``vehicle`` is the Pacifica (``common/actor_state/vehicle_parameters.py``:
    ``get_pacifica_parameters``). ``comfort`` holds the bounds of ``ego_jerk`` (8.37),
    ``ego_lat_acceleration`` (4.89), ``ego_lon_acceleration`` (-4.05, 2.40), ``ego_lon_jerk``
    (4.13), ``ego_yaw_acceleration`` (1.93) and ``ego_yaw_rate`` (0.95) from the low-level
    yamls, and the Savitzky-Golay windows of ``metrics/utils/state_extractors.py`` (8 for
    accelerations, 15 for jerks, the default 5 for the yaw signals, which ``extract_ego_yaw_rate``
    never overrides), on accelerations shifted to the box centre except the magnitude (rear
    axle): exactly the scorer's :class:`ComfortConfig` defaults, whose filters NAVSIM took from
    nuPlan.
    """

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    comfort: ComfortConfig = field(default_factory=ComfortConfig)
    #: ``metrics/utils/collision_utils.py`` / ``no_ego_at_fault_collisions.py``: ego and tracks
    #: at or below this speed count as stopped (``_get_collision_type``, ``is_track_stopped``).
    collision_stopped_speed: float = 5e-2
    #: ``no_ego_at_fault_collisions_statistics.yaml``: at-fault collisions tolerated per class
    #: before the score drops to 0 (score per class: max(0, 1 - n / (threshold + 1))).
    max_violation_threshold_vru: int = 0
    max_violation_threshold_vehicle: int = 0
    max_violation_threshold_object: int = 1
    #: ``simulation/observation/idm/utils.py``: ``is_agent_ahead`` / ``is_agent_behind`` [deg].
    ahead_angle_deg: float = 30.0
    behind_angle_deg: float = 150.0
    #: ``drivable_area_compliance_statistics.yaml`` [m].
    drivable_area_max_violation: float = 0.3
    #: ``driving_direction_compliance_statistics.yaml``: [m], [m], [s].
    driving_direction_compliance: float = 2.0
    driving_direction_violation: float = 6.0
    driving_direction_horizon_s: float = 1.0
    #: ``get_route`` in ``metrics/utils/route_extractor.py``: a lost connector is kept while the
    #: pose stays this close to it [m].
    route_connector_proximity: float = 5.0
    #: ``ego_progress_along_expert_route_statistics.yaml`` [m].
    score_progress_threshold: float = 2.0
    #: ``ego_is_making_progress_statistics.yaml``: minimum ego/expert progress ratio.
    min_progress_ratio: float = 0.2
    #: ``time_to_collision_within_bound_statistics.yaml``: [s], [s], [s].
    ttc_time_step: float = 0.1
    ttc_time_horizon: float = 3.0
    least_min_ttc: float = 0.95
    #: ``compute_time_to_collision`` default in ``time_to_collision_within_bound.py`` [m/s].
    ttc_stopped_speed: float = 5e-3
    #: ``speed_limit_compliance_statistics.yaml`` [m/s]; the devkit floors it at 1e-3.
    max_overspeed_value_threshold: float = 2.23
    #: The aggregators' weights (``metric_weights``; unlisted metrics weigh ``default_weight``).
    weights: tuple[tuple[str, float], ...] = (
        ("ego_progress_along_expert_route", 5.0),
        ("time_to_collision_within_bound", 5.0),
        ("speed_limit_compliance", 4.0),
        ("ego_is_comfortable", 2.0),
    )
    default_weight: float = 1.0
    multipliers: tuple[str, ...] = MULTIPLIERS

    def weight(self, metric: str) -> float:
        return dict(self.weights).get(metric, self.default_weight)
