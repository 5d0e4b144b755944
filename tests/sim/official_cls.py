"""nuplan-devkit v1.2's own closed-loop metrics on saved rollouts (a test oracle, run by the
devkit's python).

    python official_cls.py MAPS_ROOT HISTORY.npz [HISTORY.npz ...]
    python official_cls.py --config

prints ``{history path: {"metrics": {name: score}, "statistics": {name: value}, "score": s,
"aggregator": {name: column}, "off_drivable_steps": n}}`` as JSON; ``--config`` prints the
devkit's metric parameters (its yamls), the aggregators' weights and multipliers, and the
constants its functions take as defaults. Each :class:`~artemis.sim.history.RolloutHistory` becomes nuPlan's
``SimulationHistory``: ``EgoState.build_from_rear_axle`` with the Pacifica's parameters per step,
``DetectionsTracks`` of ``Agent`` (vehicles, pedestrians, bicycles) and ``StaticObject`` (the
other categories), ``TrafficLightStatusData``, the map from nuPlan's map factory on our
``map.gpkg``; the expert trajectory, route and the 0.1 s interval come from a minimal
``AbstractScenario``. The metrics are built by the devkit's ``build_metrics_engines`` from its
own yamls (the list of ``simulation_closed_loop_reactive_agents.yaml``), run by its
``MetricsEngine``, and the scenario score is the devkit's ``WeightedAverageMetricAggregator``
with ``closed_loop_reactive_agents_weighted_average.yaml`` (the non-reactive one has the same
weights and multipliers). The aggregator imports pyarrow only to write its parquet file, and the
devkit environment of the official-navsim tool has no pyarrow: where it is missing an empty
module stands in, and the bridge never writes the file.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import math
import os
import sys
import tempfile
import types
from collections import defaultdict
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np
import pandas
from nuplan.common.actor_state.agent import Agent
from nuplan.common.actor_state.ego_state import EgoState
from nuplan.common.actor_state.oriented_box import OrientedBox
from nuplan.common.actor_state.scene_object import SceneObjectMetadata
from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint
from nuplan.common.actor_state.static_object import StaticObject
from nuplan.common.actor_state.tracked_objects import TrackedObjects
from nuplan.common.actor_state.tracked_objects_types import AGENT_TYPES, TrackedObjectType
from nuplan.common.actor_state.vehicle_parameters import get_pacifica_parameters
from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType
from nuplan.common.maps.nuplan_map.map_factory import get_maps_api
from nuplan.planning.metrics.evaluation_metrics.common import (
    no_ego_at_fault_collisions,
    time_to_collision_within_bound,
)
from nuplan.planning.metrics.utils import state_extractors

if importlib.util.find_spec("pyarrow") is None:
    sys.modules["pyarrow"] = types.ModuleType("pyarrow")
    sys.modules["pyarrow.parquet"] = types.ModuleType("pyarrow.parquet")

from nuplan.planning.metrics.aggregator.weighted_average_metric_aggregator import (
    WeightedAverageMetricAggregator,
)
from nuplan.planning.metrics.metric_dataframe import MetricStatisticsDataFrame
from nuplan.planning.metrics.metric_engine import construct_dataframe
from nuplan.planning.scenario_builder.abstract_scenario import AbstractScenario
from nuplan.planning.script.builders import metric_builder
from nuplan.planning.script.builders.metric_builder import build_metrics_engines
from nuplan.planning.simulation.history.simulation_history import (
    SimulationHistory,
    SimulationHistorySample,
)
from nuplan.planning.simulation.observation.idm import utils as idm_utils
from nuplan.planning.simulation.observation.observation_type import DetectionsTracks
from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import (
    SimulationIteration,
)
from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory
from omegaconf import OmegaConf

from artemis.sim.history import RolloutHistory

CONFIG = Path(metric_builder.__file__).resolve().parents[1] / "config"
METRIC_SET = CONFIG / "common" / "simulation_metric" / "simulation_closed_loop_reactive_agents.yaml"
AGGREGATORS = CONFIG / "simulation" / "metric_aggregator"
AGGREGATOR = AGGREGATORS / "closed_loop_reactive_agents_weighted_average.yaml"
# Our histories start at 0 s; nuPlan's timestamps are absolute (a falsy 0 would matter to
# SpeedLimitViolationExtractor), so they are shifted by a log-like start.
START_US = 1_600_000_000_000_000
TYPES = {t.fullname: t for t in TrackedObjectType}
SCENARIO_TYPE = "closed_loop"
PLANNER = "rollout"


def time_points(history: RolloutHistory) -> list[TimePoint]:
    return [TimePoint(START_US + round(t * 1e6)) for t in history.times]


def ego_states(states: np.ndarray, stamps: list[TimePoint]) -> list[EgoState]:
    vehicle = get_pacifica_parameters()
    return [
        EgoState.build_from_rear_axle(
            rear_axle_pose=StateSE2(s[0], s[1], s[2]),
            rear_axle_velocity_2d=StateVector2D(s[3], s[4]),
            rear_axle_acceleration_2d=StateVector2D(s[5], s[6]),
            tire_steering_angle=s[7],
            time_point=stamp,
            vehicle_parameters=vehicle,
            is_in_auto_mode=True,
            angular_vel=s[9],
            angular_accel=s[10],
            tire_steering_rate=s[8],
        )
        for s, stamp in zip(states, stamps)
    ]


def detections(history: RolloutHistory, stamps: list[TimePoint]) -> list[DetectionsTracks]:
    out = []
    for frame, stamp in zip(history.agents, stamps):
        objects = []
        for token, category, box, velocity in zip(
            frame.tokens, frame.categories, frame.boxes, frame.velocities
        ):
            kind = TYPES[category]
            oriented = OrientedBox(StateSE2(box[0], box[1], box[6]), box[3], box[4], box[5])
            metadata = SceneObjectMetadata(stamp.time_us, token, None, token)
            if kind in AGENT_TYPES:
                objects.append(
                    Agent(kind, oriented, StateVector2D(velocity[0], velocity[1]), metadata)
                )
            else:
                objects.append(StaticObject(kind, oriented, metadata))
        out.append(DetectionsTracks(TrackedObjects(objects)))
    return out


def lights(history: RolloutHistory, stamps: list[TimePoint]) -> list[list[TrafficLightStatusData]]:
    return [
        [
            TrafficLightStatusData(
                TrafficLightStatusType.RED if red else TrafficLightStatusType.GREEN,
                int(connector),
                stamp.time_us,
            )
            for connector, red in frame
        ]
        for frame, stamp in zip(history.lights, stamps)
    ]


class HistoryScenario(AbstractScenario):
    """What the closed-loop metrics read of a scenario: names, map, clock, expert, route.

    The sensor, past/future and time-window getters are not read by any metric and raise."""

    def __init__(self, history: RolloutHistory, map_api: Any):
        self._history = history
        self._map_api = map_api
        self._stamps = time_points(history)
        self._expert = ego_states(history.expert, self._stamps)
        self._tracks = detections(history, self._stamps)
        self._lights = lights(history, self._stamps)

    @property
    def token(self) -> str:
        return self._history.scenario.scenario_id

    @property
    def log_name(self) -> str:
        return self._history.scenario.log_name

    @property
    def scenario_name(self) -> str:
        return self._history.scenario.scenario_id

    @property
    def ego_vehicle_parameters(self) -> Any:
        return get_pacifica_parameters()

    @property
    def scenario_type(self) -> str:
        return SCENARIO_TYPE

    @property
    def map_api(self) -> Any:
        return self._map_api

    @property
    def database_interval(self) -> float:
        return self._history.dt

    def get_number_of_iterations(self) -> int:
        return len(self._stamps)

    def get_time_point(self, iteration: int) -> TimePoint:
        return self._stamps[iteration]

    def get_mission_goal(self) -> StateSE2:
        return self._expert[-1].rear_axle

    def get_route_roadblock_ids(self) -> list[str]:
        return list(self._history.route_roadblock_ids)

    def get_expert_goal_state(self) -> StateSE2:
        return self._expert[-1].rear_axle

    def get_tracked_objects_at_iteration(self, iteration: int, future_trajectory_sampling=None):
        return self._tracks[iteration]

    def get_ego_state_at_iteration(self, iteration: int) -> EgoState:
        return self._expert[iteration]

    def get_traffic_light_status_at_iteration(
        self, iteration: int
    ) -> Generator[TrafficLightStatusData, None, None]:
        yield from self._lights[iteration]

    def _unused(self, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError("not read by the closed-loop metrics")

    get_lidar_to_ego_transform = _unused
    get_tracked_objects_within_time_window_at_iteration = _unused
    get_sensors_at_iteration = _unused
    get_past_traffic_light_status_history = _unused
    get_future_traffic_light_status_history = _unused
    get_future_timestamps = _unused
    get_past_timestamps = _unused
    get_ego_future_trajectory = _unused
    get_ego_past_trajectory = _unused
    get_past_sensors = _unused
    get_past_tracked_objects = _unused
    get_future_tracked_objects = _unused


def simulation_history(scenario: HistoryScenario, history: RolloutHistory) -> SimulationHistory:
    stamps = scenario._stamps
    ego = ego_states(history.ego, stamps)
    out = SimulationHistory(scenario.map_api, scenario.get_mission_goal())
    for i, state in enumerate(ego):
        pair = ego[i : i + 2] if i + 1 < len(ego) else ego[i - 1 : i + 1]
        out.add_sample(
            SimulationHistorySample(
                SimulationIteration(stamps[i], i),
                state,
                InterpolatedTrajectory(pair),
                scenario._tracks[i],
                scenario._lights[i],
            )
        )
    return out


def metric_config(output: Path) -> Any:
    """The devkit's closed-loop metric set, each metric from its own yaml."""
    listed = OmegaConf.load(METRIC_SET)["defaults"]
    levels: dict[str, dict[str, Any]] = {}
    for entry in listed:
        for level, names in entry.items():
            for name in names:
                path = METRIC_SET.parent / level / f"{name}.yaml"
                levels.setdefault(level, {}).update(OmegaConf.to_container(OmegaConf.load(path)))
    return OmegaConf.create(
        {
            "output_dir": str(output),
            "metric_dir": "metrics",
            "selected_simulation_metrics": None,
            "simulation_metric": levels,
        }
    )


class InMemoryAggregator(WeightedAverageMetricAggregator):
    """The devkit's aggregator, keeping its table in memory instead of a parquet file."""

    @staticmethod
    def _save_parquet(dataframe: pandas.DataFrame, save_path: Path) -> None:
        return None


def aggregate(metric_files: dict[str, list[Any]], scenario: str, output: Path) -> dict[str, Any]:
    """The aggregator's row for the scenario (metric columns and ``score``)."""
    frames: dict[str, list[pandas.DataFrame]] = defaultdict(list)
    for files in metric_files.values():
        for metric_file in files:
            key = metric_file.key
            for statistics in metric_file.metric_statistics:
                row = construct_dataframe(
                    key.log_name, key.scenario_name, key.scenario_type, key.planner_name, statistics
                )
                frames[row["metric_statistics_name"]].append(pandas.DataFrame(row))
    dataframes = {
        name: MetricStatisticsDataFrame(name, pandas.concat(parts, ignore_index=True))
        for name, parts in frames.items()
    }
    cfg = OmegaConf.load(AGGREGATOR)
    (spec,) = cfg.values()
    aggregator = InMemoryAggregator(
        name=spec["name"],
        metric_weights=dict(spec["metric_weights"]),
        file_name="closed_loop_score",
        aggregator_save_path=output / "aggregator",
        multiple_metrics=list(spec["multiple_metrics"]),
        challenge_name=spec["challenge_name"],
    )
    aggregator(metric_dataframes=dataframes)
    table = aggregator.aggregated_metric_dataframe
    (row,) = table[table["scenario"] == scenario].to_dict("records")
    return row


def _plain(value: Any) -> Any:
    value = value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def score(path: Path, maps_root: str) -> dict[str, Any]:
    history = RolloutHistory.load(path)
    version = os.environ.get("NUPLAN_MAP_VERSION", "nuplan-maps-v1.0")
    map_api = get_maps_api(maps_root, version, history.scenario.map_location)
    scenario = HistoryScenario(history, map_api)
    sim_history = simulation_history(scenario, history)
    with tempfile.TemporaryDirectory() as tmp:
        output = Path(tmp)
        (engine,) = build_metrics_engines(metric_config(output), [scenario]).values()
        metric_files = engine.compute(sim_history, scenario, PLANNER)
        metrics, statistics, off_steps = {}, {}, None
        for files in metric_files.values():
            for metric_file in files:
                for result in metric_file.metric_statistics:
                    if result.metric_score is not None:
                        metrics[result.name] = float(result.metric_score)
                    for stat in result.statistics:
                        statistics[stat.name] = _plain(stat.value)
                    if result.name == "corners_in_drivable_area":
                        off_steps = sum(v == 0.0 for v in result.time_series.values)
        row = aggregate(metric_files, scenario.scenario_name, output)
    return {
        "metrics": metrics,
        "statistics": statistics,
        "score": _plain(row["score"]),
        "aggregator": {k: _plain(v) for k, v in row.items() if k in metrics},
        "off_drivable_steps": off_steps,
    }


def _default(function: Any, parameter: str) -> Any:
    return inspect.signature(function).parameters[parameter].default


def devkit_config() -> dict[str, Any]:
    """The metric yamls' parameters, both aggregators, and the functions' default constants."""
    levels = OmegaConf.to_container(metric_config(Path("."))["simulation_metric"])
    metrics = {
        spec["name"]: {
            k: v for k, v in spec.items() if not k.startswith("_") and k != "required_metrics"
        }
        for level in levels.values()
        for spec in level.values()
    }
    aggregators = {}
    for kind in ("nonreactive", "reactive"):
        (spec,) = OmegaConf.load(
            AGGREGATORS / f"closed_loop_{kind}_agents_weighted_average.yaml"
        ).values()
        aggregators[kind] = {
            "metric_weights": dict(spec["metric_weights"]),
            "multiple_metrics": list(spec["multiple_metrics"]),
        }
    vehicle = get_pacifica_parameters()
    return {
        "metrics": metrics,
        "aggregators": aggregators,
        "defaults": {
            "collision_stopped_speed": _default(
                no_ego_at_fault_collisions._get_collision_type, "stopped_speed_threshold"
            ),
            "track_stopped_speed": _default(idm_utils.is_track_stopped, "stopped_speed_threshhold"),
            "ttc_stopped_speed": _default(
                time_to_collision_within_bound.compute_time_to_collision, "stopped_speed_threshold"
            ),
            "ahead_angle_deg": _default(idm_utils.is_agent_ahead, "angle_tolerance"),
            "behind_angle_deg": _default(idm_utils.is_agent_behind, "angle_tolerance"),
            "accel_window": _default(state_extractors.extract_ego_acceleration, "window_length"),
            "jerk_window": _default(state_extractors.extract_ego_jerk, "window_length"),
            "yaw_window": _default(state_extractors.approximate_derivatives, "window_length"),
            "decimals": _default(state_extractors.extract_ego_acceleration, "decimals"),
            "vehicle": {
                "width": vehicle.width,
                "front_length": vehicle.front_length,
                "rear_length": vehicle.rear_length,
                "wheel_base": vehicle.wheel_base,
                "rear_axle_to_center": vehicle.rear_axle_to_center,
            },
        },
    }


def main(argv: list[str]) -> None:
    if argv == ["--config"]:
        json.dump(devkit_config(), sys.stdout)
        return
    maps_root, *paths = argv
    json.dump({p: score(Path(p), maps_root) for p in paths}, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1:])
