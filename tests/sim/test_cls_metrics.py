"""nuPlan's closed-loop metrics (artemis.sim.metrics) on constructed rollouts, without the devkit.

Each multiplier and weighted term is driven to its values on a generated split: the expert scores
1 everywhere, a collision at fault (a slow car ahead) 0 and a traffic cone 0.5 while being
rear-ended does not count, off-road drifting 0, driving into the oncoming lane or backing up
0 or 0.5, stopping makes no progress, a surging speed is uncomfortable, speeding costs its
share; the aggregation, the report and the config are checked on their own.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from histories import (
    DT,
    ExpertPath,
    LogReplay,
    build_history,
    clock,
    generated_logs,
    object_on_path,
    read_log,
    rollout,
    with_object,
)

from artemis.sim.history import RolloutHistory
from artemis.sim.metrics import (
    MULTIPLIERS,
    WEIGHTED,
    CLSConfig,
    closed_loop_score,
    rollout_map,
    scenario_score,
    score_rollout,
)
from artemis.sim.metrics_comfort import (
    COMFORT_METRICS,
    closest_observation,
    comfort_bounds,
    comfort_signals,
)
from artemis.sim.metrics_map import RouteMap
from artemis.world.scoring.comfort import comfort_checks
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT, LOGS, SEED = "cls", 3, 5
# The scorer's comfort_checks order -> our metric names.
CHECK_ORDER = (
    "ego_lon_acceleration",
    "ego_lat_acceleration",
    "ego_jerk",
    "ego_lon_jerk",
    "ego_yaw_acceleration",
    "ego_yaw_rate",
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> list[LogReplay]:
    root = tmp_path_factory.mktemp("cls_world")
    list(generate_split(root, SPLIT, LOGS, SEED, WorldConfig(), sensors=False))
    return [read_log(root, SPLIT, name) for name in generated_logs(root, SPLIT)]


@pytest.fixture(scope="module")
def straight(logs) -> LogReplay:
    """A log whose expert drives straight through at a good speed (the slowest is skipped)."""
    return max(logs, key=lambda log: ExpertPath(log).arc[-1] / log.duration)


def _score(history: RolloutHistory):
    return score_rollout(history)


def test_expert_scores_one(logs):
    for log in logs:
        result = _score(build_history(log, "expert"))
        for name in (*MULTIPLIERS, "ego_progress_along_expert_route"):
            assert result.metrics[name] == 1.0, (log.log_name, name)
        assert result.report.route_completion == pytest.approx(1.0)
        assert result.report.at_fault_collisions == 0
        assert result.report.time_off_drivable_area_s == 0.0


def test_expert_with_every_metric_at_one_has_cls_one(straight):
    result = _score(build_history(straight, "expert"))
    assert result.metrics == dict.fromkeys(result.metrics, 1.0)
    assert result.score == 1.0


def test_collision_with_a_slow_car_ahead_is_at_fault(straight):
    result = _score(build_history(straight, "lead"))
    assert result.metrics["no_ego_at_fault_collisions"] == 0.0
    assert result.metrics["time_to_collision_within_bound"] == 0.0
    assert result.report.at_fault_collisions == 1
    assert result.report.min_ttc_s == 0.0
    assert result.score == 0.0


def test_collision_with_an_object_halves_the_score(straight):
    result = _score(build_history(straight, "cone"))
    assert result.metrics["no_ego_at_fault_collisions"] == 0.5
    unhurt = scenario_score({**result.metrics, "no_ego_at_fault_collisions": 1.0})
    assert result.score == pytest.approx(0.5 * unhurt)


def test_being_rear_ended_is_not_at_fault(straight):
    path = ExpertPath(straight)
    times = clock(8.0)
    ego_xy, ego_h = path.at_time(times)
    ego_arc = np.array([path.arc_at_time(t) for t in times])
    # A car 12 m behind closing at 6 m/s above the ego's speed.
    arc = ego_arc - 12.0 + 6.0 * times
    boxes, velocity = object_on_path(path, arc, (4.6, 1.9, 1.6))
    agents = with_object(
        rollout(straight, times, ego_xy, ego_h).agents, "chaser", "vehicle", boxes, velocity
    )
    result = _score(rollout(straight, times, ego_xy, ego_h, agents=agents, name="rear_ended"))
    assert result.statistics["number_of_all_collisions"] >= 1
    assert result.metrics["no_ego_at_fault_collisions"] == 1.0
    assert result.report.at_fault_collisions == 0


def test_hitting_a_stopped_ego_is_not_at_fault(straight):
    path = ExpertPath(straight)
    times = clock(6.0)
    ego_xy, ego_h = path.at_arc(np.full(len(times), 30.0))
    boxes, velocity = object_on_path(path, 15.0 + 5.0 * times, (4.6, 1.9, 1.6))
    agents = with_object(
        rollout(straight, times, ego_xy, ego_h).agents, "chaser", "vehicle", boxes, velocity
    )
    result = _score(rollout(straight, times, ego_xy, ego_h, agents=agents, name="stopped"))
    assert result.statistics["number_of_all_collisions"] >= 1
    assert result.metrics["no_ego_at_fault_collisions"] == 1.0


def test_off_road_fails_the_drivable_area(logs):
    for log in logs:
        result = _score(build_history(log, "offroad"))
        assert result.metrics["drivable_area_compliance"] == 0.0, log.log_name
        assert result.score == 0.0
        assert result.report.time_off_drivable_area_s > 1.0
        assert result.statistics["corners_in_drivable_area"] == 0.0


def test_oncoming_lane_fails_the_driving_direction(straight):
    result = _score(build_history(straight, "oncoming"))
    assert result.metrics["driving_direction_compliance"] == 0.0
    assert result.statistics["min_progress_along_driving_direction_in_1_second_interval"] <= -6.0


@pytest.mark.parametrize(("speed", "expected"), [(4.0, 0.5), (10.0, 0.0)])
def test_backing_up_against_the_lane(straight, speed, expected):
    # 11 samples of 0.1 s hold 1.1 s of motion: 4.4 m (0.5) or 11 m (0).
    path = ExpertPath(straight)
    times = clock(4.0)
    start = path.arc_at_time(straight.duration)
    ego_xy, ego_h = path.at_arc(start - speed * times)
    result = _score(rollout(straight, times, ego_xy, ego_h, name="reverse"))
    assert result.metrics["driving_direction_compliance"] == expected
    assert result.metrics["ego_progress_along_expert_route"] == 0.0
    assert result.metrics["ego_is_making_progress"] == 0.0


def test_stopping_makes_no_progress(logs):
    for log in logs:
        result = _score(build_history(log, "stopping"))
        assert result.metrics["ego_progress_along_expert_route"] < 0.2
        assert result.metrics["ego_is_making_progress"] == 0.0
        assert result.score == 0.0
        assert result.report.route_completion < 0.2


def test_standing_still_behind_a_standing_expert_is_full_progress(straight):
    times = clock(5.0)
    xy, heading = ExpertPath(straight).at_time(np.zeros(len(times)))
    history = rollout(straight, times, xy, heading)
    history.expert[:] = history.ego
    result = _score(history)
    assert result.metrics["ego_progress_along_expert_route"] == 1.0  # both under 2 m


def test_surging_speed_is_uncomfortable(straight):
    comfortable = _score(build_history(straight, "expert"))
    jerky = _score(build_history(straight, "jerky"))
    assert comfortable.metrics["ego_is_comfortable"] == 1.0
    assert jerky.metrics["ego_is_comfortable"] == 0.0
    assert jerky.report.max_abs_jerk > comfortable.report.max_abs_jerk


def test_comfort_signals_are_the_scorers_filters(logs):
    cfg = CLSConfig()
    for log in logs:
        for variant in ("expert", "jerky", "speeding"):
            states = build_history(log, variant).ego
            signals = comfort_signals(states, DT, cfg.comfort, cfg.vehicle)
            bounds = comfort_bounds(cfg.comfort)
            ours = [
                bool(np.all((signals[m] > bounds[m][0]) & (signals[m] < bounds[m][1])))
                for m in CHECK_ORDER
            ]
            scorer = comfort_checks(states[None], DT, cfg.comfort, cfg.vehicle)[0]
            assert ours == scorer.tolist(), (log.log_name, variant)
    assert set(CHECK_ORDER) == set(COMFORT_METRICS)


def test_speeding_costs_its_share(straight):
    history = build_history(straight, "speeding")
    result = _score(history)
    rmap = RouteMap(rollout_map(history))
    limit = max(e.speed_limit_mps for e in rmap.edges.values())
    speeds = np.hypot(history.ego[:, 3], history.ego[:, 4])
    duration = history.times[-1] - history.times[0]
    expected = 1.0 - np.sum(np.clip(speeds - limit, 0, None)) * DT / (2.23 * duration)
    assert 0.0 < expected < 1.0
    assert result.metrics["speed_limit_compliance"] == pytest.approx(expected, abs=1e-6)
    assert _score(build_history(straight, "expert")).metrics["speed_limit_compliance"] == 1.0


def test_red_light_runs_count_entries_into_red_connectors(logs):
    runs = []
    for log in logs:
        history = build_history(log, "expert")
        connectors = sorted(
            e.id for e in RouteMap(rollout_map(history)).edges.values() if e.is_connector
        )
        lit = {
            red: dataclasses.replace(
                history, lights=[[(c, red) for c in connectors] for _ in history.times]
            )
            for red in (False, True)
        }
        assert _score(lit[False]).report.red_light_runs == 0
        runs.append(_score(lit[True]).report.red_light_runs)
    assert max(runs) >= 1  # a log whose expert crosses a junction


def test_scenario_score_is_the_aggregators_formula():
    metrics = dict.fromkeys((*MULTIPLIERS, *WEIGHTED), 1.0)
    assert scenario_score(metrics) == 1.0
    metrics["speed_limit_compliance"] = 0.5
    assert scenario_score(metrics) == pytest.approx((5 + 5 + 4 * 0.5 + 2) / 16)
    metrics["driving_direction_compliance"] = 0.5
    assert scenario_score(metrics) == pytest.approx(0.5 * 14 / 16)
    metrics["no_ego_at_fault_collisions"] = 0.0
    assert scenario_score(metrics) == 0.0


def test_config_holds_the_devkit_values():
    cfg = CLSConfig()
    assert dict(cfg.weights) == {
        "ego_progress_along_expert_route": 5.0,
        "time_to_collision_within_bound": 5.0,
        "speed_limit_compliance": 4.0,
        "ego_is_comfortable": 2.0,
    }
    assert set(cfg.multipliers) == set(MULTIPLIERS)
    assert cfg.weight("anything_else") == 1.0
    assert (cfg.vehicle.length, cfg.vehicle.width, cfg.vehicle.rear_axle_to_center) == (
        pytest.approx(5.176),
        2.297,
        1.461,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.least_min_ttc = 0.5  # type: ignore[misc]


def test_closed_loop_score_is_the_mean_and_json_is_finite(logs):
    results = [_score(build_history(logs[0], v)) for v in ("expert", "stopping")]
    assert closed_loop_score(results) == pytest.approx(np.mean([r.score for r in results]))
    stopped = results[1].to_dict()
    json.dumps(stopped, allow_nan=False)
    assert stopped["scenario_id"] == results[1].scenario_id
    with pytest.raises(ValueError, match="no scenarios"):
        closed_loop_score([])


def test_saved_and_loaded_rollouts_score_the_same(straight, tmp_path):
    history = build_history(straight, "oncoming")
    loaded = RolloutHistory.load(history.save(tmp_path / "h.npz"))
    assert _score(loaded).to_dict() == _score(history).to_dict()


def test_too_short_a_rollout_is_refused(straight):
    history = build_history(straight, "expert")
    short = dataclasses.replace(
        history,
        times=history.times[:3],
        ego=history.ego[:3],
        expert=history.expert[:3],
        agents=history.agents[:3],
        lights=history.lights[:3],
    )
    with pytest.raises(ValueError, match="at least 4 steps"):
        score_rollout(short)


def test_p90_is_the_devkits_closest_observation():
    # 55 values: the virtual index 55 * 0.9 - 1.5 = 48 is a tie; numpy 1.x (the devkit's)
    # takes order statistic 48 there, numpy 2 takes 49.
    assert closest_observation(np.arange(55.0), 0.9) == 48.0
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 10, 31, 151):
        values = rng.normal(size=n)
        index = n * 0.9 - 1.5
        if index != np.floor(index):  # no tie: every numpy agrees
            expected = np.nanpercentile(values, 90, method="closest_observation")
            assert closest_observation(values, 0.9) == expected
