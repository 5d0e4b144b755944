"""nuPlan's closed-loop score (CLS), exactly as nuplan-devkit v1.2 defines it, for one rollout.

A :class:`~artemis.sim.history.RolloutHistory` and its map give the devkit's eight scored
metrics (``planning/metrics/evaluation_metrics/common/``, parameters from
``script/config/common/simulation_metric/``, all in :class:`CLSConfig`):

* multipliers: ``no_ego_at_fault_collisions`` (1, or the product over VRUs, vehicles and
  objects of max(0, 1 - n / (threshold + 1))), ``drivable_area_compliance`` (0 once a corner is
  ≥ 0.3 m off the drivable area), ``driving_direction_compliance`` (1 / 0.5 / 0 as the worst
  1 s of progress against the lane's direction stays under 2 m / 6 m / beyond) and
  ``ego_is_making_progress`` (the progress ratio below is ≥ 0.2);
* weighted terms: ``ego_progress_along_expert_route`` (5; ego / expert progress along the
  expert's route, both floored at 2 m, capped at 1, 0 below -2 m), ``time_to_collision_within_bound``
  (5; every TTC over 0.95 s), ``speed_limit_compliance`` (4; 1 - Σ overspeed · dt /
  (2.23 m/s · duration)) and ``ego_is_comfortable`` (2; six filtered signals within bounds);

and the scenario's score as the aggregator computes it (``metrics/aggregator/
weighted_average_metric_aggregator.py``): the weighted average of the terms times the
multipliers. CLS-NR and CLS-R are this score on the non-reactive and reactive rollouts, averaged
over scenarios (the aggregator's final score is the plain mean: each scenario type's mean,
weighted by its number of scenarios). Every metric is checked against the devkit's own classes
on the same histories by ``tests/sim/test_cls_official.py``.

Each score also carries the devkit's statistics and a :class:`ScenarioReport` of what a reader
wants per scenario. ``red_light_runs`` is *our* definition (nuPlan's closed-loop score has no
traffic-light metric): the steps at which the ego's centre enters a lane connector (of the
devkit's driven route, which resolves overlapping connectors to the one the ego ends up in)
that is red at that step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from artemis.sim.history import RolloutHistory
from artemis.sim.metrics_collisions import (
    Box,
    Collisions,
    find_collisions,
    frame_tracks,
    time_to_collision,
)
from artemis.sim.metrics_comfort import (
    COMFORT_METRICS,
    comfort_bounds,
    comfort_signals,
    series_statistics,
    within_bounds,
)
from artemis.sim.metrics_config import MULTIPLIERS, WEIGHTED, CLSConfig
from artemis.sim.metrics_map import RouteMap, route_map
from artemis.sim.metrics_route import (
    ProgressAlongRoute,
    Route,
    corners_route,
    corners_share_or_connect,
    driven_route,
    roadblock_pairs,
    simplified_route,
)
from artemis.world.navsim.maps import NuPlanMap, load_map
from artemis.world.scoring.states import CENTER, HEADING, VX, VY, ego_coords

__all__ = [
    "MULTIPLIERS",
    "WEIGHTED",
    "CLSConfig",
    "ClosedLoopScore",
    "ScenarioReport",
    "closed_loop_score",
    "rollout_map",
    "scenario_score",
    "score_rollout",
]

MIN_STEPS = 4  # the yaw-acceleration filter (order 3) needs a window of 4 samples at least


@dataclass(frozen=True)
class ScenarioReport:
    """Per-scenario figures beside the score.

    ``route_completion``: ego / expert progress along the expert's route, clipped to [0, 1]
    (1 where the expert does not progress); ``time_off_drivable_area_s``: time with a corner of
    the ego outside nuPlan's drivable area; ``min_ttc_s``: the smallest TTC (inf: none within the
    3 s horizon); ``max_abs_jerk``: the largest |ego_jerk| [m/s³]; ``first_off_drivable_s``:
    when a corner first left the drivable area (None: never), and ``off_side`` on which side of
    its lane the ego then was (``left`` / ``right`` by its lane-frame offset; None: never off,
    or a history without the lane frame); ``last_off_drivable_s``: the last tick with a corner
    outside; ``off_drivable_departures``: how often the ego went from inside to outside (a start
    already outside is not a departure).
    """

    route_completion: float
    at_fault_collisions: int
    time_off_drivable_area_s: float
    red_light_runs: int
    min_ttc_s: float
    max_abs_jerk: float
    first_off_drivable_s: float | None = None
    off_side: str | None = None
    last_off_drivable_s: float | None = None
    off_drivable_departures: int = 0


@dataclass(frozen=True)
class ClosedLoopScore:
    """One rollout's metric scores (the devkit's names), statistics, report and score."""

    scenario_id: str
    traffic: str
    planner: str
    metrics: dict[str, float]
    statistics: dict[str, float]
    report: ScenarioReport
    score: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: infinite values (no projected collision) become None."""
        return _finite(asdict(self))


def _finite(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def scenario_score(metrics: dict[str, float], cfg: CLSConfig | None = None) -> float:
    """The aggregator's scenario score: Π multipliers × Σ w·m / Σ w over the other metrics
    (``WeightedAverageMetricAggregator._compute_scenario_score``)."""
    cfg = cfg or CLSConfig()
    factor, total, weights = 1.0, 0.0, 0.0
    for name, value in metrics.items():
        if name in cfg.multipliers:
            factor *= value
        else:
            weights += cfg.weight(name)
            total += cfg.weight(name) * value
    return factor * (total / weights if weights else 0.0)


def closed_loop_score(scores: Iterable[ClosedLoopScore]) -> float:
    """CLS over scenarios: the mean of their scores (the aggregator's ``final_score``)."""
    values = [s.score for s in scores]
    if not values:
        raise ValueError("no scenarios to average")
    return float(np.mean(values))


def rollout_map(history: RolloutHistory) -> NuPlanMap:
    """The map a rollout was driven on: ``<data_root>/maps``, its location."""
    return load_map(Path(history.scenario.data_root) / "maps", history.scenario.map_location)


def _time_us(times: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(times, dtype=np.float64) * 1e6).astype(np.int64)


def _drivable_area(
    rmap: RouteMap,
    corners: np.ndarray,
    corner_objects: list[list[list]],
    center_route: Route,
    cfg: CLSConfig,
) -> tuple[bool, np.ndarray]:
    """(far from the drivable area at some step, [T] a corner outside it)
    (``DrivableAreaComplianceStatistics.extract_metric``)."""
    far = False
    outside_steps = np.zeros(len(corners), dtype=bool)
    for t, (step, objects, center_objects) in enumerate(zip(corners, corner_objects, center_route)):
        outside = [
            xy for xy, objs in zip(step, objects) if not objs and not rmap.in_drivable_area(xy)
        ]
        outside_steps[t] = bool(outside)
        for xy in outside:
            if far:
                break
            point = shapely.Point(xy[0], xy[1])
            if center_objects and (
                min(obj.polygon.distance(point) for obj in center_objects)
                < cfg.drivable_area_max_violation
            ):
                continue
            distance = rmap.distance_to_drivable_area(xy)
            far = distance is None or distance >= cfg.drivable_area_max_violation
    return far, outside_steps


def direction_windows(
    centers: np.ndarray, route: Route, time_us: np.ndarray, cfg: CLSConfig
) -> np.ndarray:
    """[T] the ego's progress along its lanes' direction over the ``driving_direction_horizon_s``
    window ending at each step (``DrivingDirectionComplianceStatistics``); also what the
    pictures mark as driving against traffic."""
    progress: list[float] = []
    prev_distance: float | None = None
    prev_id = route[0][0].id if route and route[0] else None
    for xy, objs in zip(centers, route):
        if not objs:
            progress.append(0.0)
            continue
        if prev_id and objs[0].id == prev_id:
            distance = float(objs[0].baseline.project(shapely.Point(xy[0], xy[1])))
            made = distance - prev_distance if prev_distance is not None and distance else 0.0
            progress.append(made)
            prev_distance = distance
        else:
            prev_distance = None
            progress.append(0.0)
            prev_id = objs[0].id
    step_us = float(np.mean(np.diff(time_us))) if len(time_us) > 1 else 1e5
    horizon = int(cfg.driving_direction_horizon_s * 1e6 / step_us)
    return np.array(
        [sum(progress[max(0, i - horizon) : i + 1]) for i in range(len(progress))], dtype=float
    )


def _driving_direction(
    centers: np.ndarray, route: Route, time_us: np.ndarray, cfg: CLSConfig
) -> tuple[float, float]:
    """(score, min progress along the lanes' direction over any 1 s window)
    (``DrivingDirectionComplianceStatistics``)."""
    worst = abs(float(min(direction_windows(centers, route, time_us, cfg))))
    if worst < cfg.driving_direction_compliance:
        score = 1.0
    elif worst < cfg.driving_direction_violation:
        score = 0.5
    else:
        score = 0.0
    return score, -worst


def _speed_limit_compliance(
    states: np.ndarray, route: Route, rmap: RouteMap, time_us: np.ndarray, cfg: CLSConfig
) -> tuple[float, np.ndarray]:
    """(score, [T] overspeed) (``SpeedLimitComplianceStatistics``): a lane's limit, or in
    connectors the largest limit of their entry and exit lanes; no limit, no violation."""
    overspeed = np.zeros(len(states))
    for t, (state, objs) in enumerate(zip(states, route)):
        if not objs:
            continue
        if objs[0].is_connector:
            limits = [
                lane.speed_limit_mps
                for obj in objs
                for lane in rmap.outgoing(obj) + rmap.incoming(obj)
            ]
        else:
            limits = [objs[0].speed_limit_mps]
        if limits and all(limits):
            excess = float(np.hypot(state[VX], state[VY])) - max(limits)
            overspeed[t] = max(excess, 0.0)
    if not np.any(overspeed > 0):
        return 1.0, overspeed
    dt = np.mean(np.diff(time_us)) * 1e-6
    duration = (time_us[-1] - time_us[0]) * 1e-6
    if duration <= 0:
        return 1.0, overspeed
    threshold = max(cfg.max_overspeed_value_threshold, 1e-3)
    loss = np.sum(overspeed) * dt / (threshold * duration)
    return float(max(0.0, 1.0 - loss)), overspeed


def _progress(
    rmap: RouteMap, ego_centers: np.ndarray, expert_centers: np.ndarray, cfg: CLSConfig
) -> tuple[float, float, float]:
    """(ratio, ego progress, expert progress) along the expert's route
    (``EgoProgressAlongExpertRouteStatistics``); ratio 1 where no lane holds the expert."""
    route = simplified_route(driven_route(rmap, expert_centers, cfg))
    if not route:
        return 1.0, 0.0, 0.0
    pairs = roadblock_pairs(route)
    ego = float(np.sum(ProgressAlongRoute(rmap, pairs)(ego_centers)))
    expert = float(np.sum(ProgressAlongRoute(rmap, pairs)(expert_centers)))
    threshold = cfg.score_progress_threshold
    if ego < -threshold:
        return 0.0, ego, expert
    return min(1.0, max(ego, threshold) / max(expert, threshold)), ego, expert


def _red_light_runs(history: RolloutHistory, route: Route) -> int:
    runs = 0
    for t in range(1, len(route)):
        before = {obj.id for obj in route[t - 1]}
        entered = {obj.id for obj in route[t] if obj.is_connector} - before
        red = {str(cid) for cid, is_red in history.lights[t] if is_red}
        runs += bool(entered & red)
    return runs


def _first_departure(
    history: RolloutHistory, off_steps: np.ndarray
) -> tuple[float | None, str | None]:
    """When the ego first left the drivable area, and on which side of its lane it was."""
    if not off_steps.any():
        return None, None
    first = int(np.argmax(off_steps))
    offsets = history.meta.get("lane_frame", {}).get("tick_offset_m")
    side = None
    if offsets is not None and first < len(offsets):
        side = "left" if offsets[first] > 0 else "right"
    return float(history.times[first] - history.times[0]), side


def score_rollout(
    history: RolloutHistory,
    nuplan_map: NuPlanMap | None = None,
    cfg: CLSConfig | None = None,
) -> ClosedLoopScore:
    """nuPlan's closed-loop metrics and score of one rollout (map: the rollout's own by default)."""
    cfg = cfg or CLSConfig()
    steps = len(history.times)
    if steps < MIN_STEPS:
        raise ValueError(f"a rollout needs at least {MIN_STEPS} steps to score, got {steps}")
    time_us = _time_us(history.times)
    if np.any(np.diff(time_us) <= 0):
        raise ValueError("rollout times must increase strictly")
    rmap = route_map(nuplan_map if nuplan_map is not None else rollout_map(history))
    states = history.ego
    coords = ego_coords(states, cfg.vehicle)
    centers, corners = coords[:, CENTER], coords[:, :CENTER]
    expert_centers = ego_coords(history.expert, cfg.vehicle)[:, CENTER]

    center_route = driven_route(rmap, centers, cfg)
    corner_objects = corners_route(rmap, corners)
    in_common = np.array([corners_share_or_connect(rmap, objs) for objs in corner_objects])

    vehicle = cfg.vehicle
    ego_boxes = [
        Box.at(c[0], c[1], s[HEADING], vehicle.length, vehicle.width)
        for c, s in zip(centers, states)
    ]
    tracks = [frame_tracks(frame) for frame in history.agents]
    collisions: Collisions = find_collisions(states, ego_boxes, tracks, in_common, cfg)
    ttc = time_to_collision(states, ego_boxes, tracks, in_common, collisions, rmap, cfg)
    far, off_steps = _drivable_area(rmap, corners, corner_objects, center_route, cfg)
    direction, min_direction_progress = _driving_direction(centers, center_route, time_us, cfg)
    speed_score, overspeed = _speed_limit_compliance(states, center_route, rmap, time_us, cfg)
    ratio, ego_progress, expert_progress = _progress(rmap, centers, expert_centers, cfg)

    dt = float(np.diff(time_us / 1e6).mean())
    signals = comfort_signals(states, dt, cfg.comfort, cfg.vehicle)
    bounds = comfort_bounds(cfg.comfort)
    comfortable = all(within_bounds(signals[m], bounds[m]) for m in COMFORT_METRICS)

    metrics = {
        "no_ego_at_fault_collisions": collisions.score(cfg),
        "drivable_area_compliance": 0.0 if far else 1.0,
        "ego_is_making_progress": float(ratio >= cfg.min_progress_ratio),
        "driving_direction_compliance": direction,
        "ego_progress_along_expert_route": float(ratio),
        "time_to_collision_within_bound": float(np.all(ttc > cfg.least_min_ttc)),
        "speed_limit_compliance": speed_score,
        "ego_is_comfortable": float(comfortable),
    }
    statistics = {
        "number_of_all_at_fault_collisions": float(len(collisions.at_fault)),
        "number_of_all_collisions": float(len(collisions.events)),
        "min_time_to_collision": float(np.min(ttc)),
        "ego_total_progress_along_route": ego_progress,
        "expert_total_progress_along_route": expert_progress,
        "min_progress_along_driving_direction_in_1_second_interval": min_direction_progress,
        "corners_in_drivable_area": float(not off_steps.any()),
        "max_overspeed": float(np.max(overspeed)),
    }
    for name in COMFORT_METRICS:
        statistics.update(series_statistics(name, signals[name]))
    dt_s = float(np.mean(np.diff(time_us)) * 1e-6)
    completion = (
        1.0 if expert_progress <= 0 else float(np.clip(ego_progress / expert_progress, 0, 1))
    )
    first_off, side = _first_departure(history, off_steps)
    report = ScenarioReport(
        route_completion=completion,
        at_fault_collisions=len(collisions.at_fault),
        time_off_drivable_area_s=float(off_steps.sum()) * dt_s,
        red_light_runs=_red_light_runs(history, center_route),
        min_ttc_s=float(np.min(ttc)),
        max_abs_jerk=float(np.max(np.abs(signals["ego_jerk"]))),
        first_off_drivable_s=first_off,
        off_side=side,
        last_off_drivable_s=(
            float(history.times[np.flatnonzero(off_steps)[-1]] - history.times[0])
            if off_steps.any()
            else None
        ),
        off_drivable_departures=int(np.sum(off_steps[1:] & ~off_steps[:-1])),
    )
    return ClosedLoopScore(
        history.scenario.scenario_id,
        history.traffic,
        history.planner,
        metrics,
        statistics,
        report,
        scenario_score(metrics, cfg),
    )
