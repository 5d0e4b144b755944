"""Our closed-loop score matches nuplan-devkit v1.2's own metric classes on the same rollouts.

Rollouts of a generated split of four layouts (a merge, a cross with a right turn, a T-junction,
a roundabout; ``histories.py``: the expert, and drives off the road, into the oncoming lane,
speeding, stopping, backing up, into a slow car and a cone ahead, with surging speed; 36 in
all) are saved as ``.npz``; ``official_cls.py`` rebuilds each as nuPlan's
``SimulationHistory`` in the devkit's python and runs the devkit's closed-loop metric set and
its weighted-average aggregator. Every scored metric and the scenario score must agree within
1e-3 on every rollout, the statistics behind them (progress totals, minimum TTC, at-fault
counts, the comfort signals' max/min/mean/p90, the corners' drivable-area series) too, and
``CLSConfig`` must hold the devkit's parameters.

The same holds on real closed-loop rollouts of the simulator (``artemis.sim.loop``): the expert
and constant velocity, non-reactive and reactive, on the same split.

Every metric of the devkit's closed-loop set runs on our data, so none is left out. Two report
fields have no devkit counterpart and are not compared: ``red_light_runs`` (our definition;
nuPlan's closed-loop score has no traffic-light metric) and ``route_completion``, which is
checked through the progress totals it is the ratio of.

Skipped, with its reason, where ``ARTEMIS_NAVSIM_PYTHON`` does not name a python in which
nuplan-devkit and this project import (.ci/run builds one).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from histories import VARIANTS, build_history, generated_logs, read_log

from artemis.sim.history import ScenarioRef
from artemis.sim.metrics import MULTIPLIERS, WEIGHTED, CLSConfig, score_rollout
from artemis.sim.metrics_comfort import COMFORT_METRICS
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

ENV_VAR = "ARTEMIS_NAVSIM_PYTHON"
SKIP_REASON = (
    f"the official nuplan-devkit is not configured: set {ENV_VAR} to the python of an "
    "environment where nuplan-devkit imports and this project is installed "
    "(scripts/install_navsim_agent.sh PYTHON); .ci/run builds one"
)
PYTHON = os.environ.get(ENV_VAR)
pytestmark = [pytest.mark.slow, pytest.mark.skipif(not PYTHON, reason=SKIP_REASON)]

BRIDGE = Path(__file__).resolve().parent / "official_cls.py"
SPLIT, LOGS, SEED = "cls_official", 4, 5
LAYOUTS = {"merge": 1.0, "cross": 1.0, "t_junction": 1.0, "roundabout": 1.0}
LOOP_PLANNERS = ("expert", "constant-velocity")
LOOP_START_FRAME = 3  # NAVSIM's 1.5 s of history before it
TOL = 1e-3
TIMEOUT_S = 1200
STATISTICS = (
    "number_of_all_at_fault_collisions",
    "min_time_to_collision",
    "ego_total_progress_along_route",
    "expert_total_progress_along_route",
    "min_progress_along_driving_direction_in_1_second_interval",
    "corners_in_drivable_area",
    *(f"{s}_{m}" for m in COMFORT_METRICS for s in ("max", "min", "avg", "p90")),
)


def _devkit(*args: str, maps_root: Path | None = None) -> dict:
    env = {
        **os.environ,
        "NUPLAN_MAP_VERSION": "nuplan-maps-v1.0",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    if maps_root is not None:
        env["NUPLAN_MAPS_ROOT"] = str(maps_root)
    result = subprocess.run(
        [str(PYTHON), str(BRIDGE), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=TIMEOUT_S,
    )
    if result.returncode != 0:
        raise RuntimeError(f"official_cls.py failed:\n{result.stderr[-4000:]}")
    return json.loads(result.stdout)


def _score_both(root: Path, histories: dict) -> dict:
    """{name: (history, ours, official)}, the devkit run once on all of them."""
    folder = root / "histories"
    paths = {name: str(h.save(folder / f"{name}.npz")) for name, h in histories.items()}
    official = _devkit(str(root / "maps"), *paths.values(), maps_root=root / "maps")
    return {
        name: (history, score_rollout(history), official[paths[name]])
        for name, history in histories.items()
    }


@pytest.fixture(scope="module")
def world_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cls_official")
    world = WorldConfig().with_mix(LAYOUTS, None)
    list(generate_split(root, SPLIT, LOGS, SEED, world, sensors=False))
    return root


@pytest.fixture(scope="module")
def rollouts(world_root):
    """Every variant of every generated log."""
    histories = {}
    for log_name in generated_logs(world_root, SPLIT):
        log = read_log(world_root, SPLIT, log_name)
        for variant in VARIANTS:
            histories[f"{log_name}_{variant}"] = build_history(log, variant)
    return _score_both(world_root, histories)


@pytest.fixture(scope="module")
def loop_rollouts(world_root):
    """The simulator's own rollouts of ``LOOP_PLANNERS``, both kinds of traffic."""
    loop = pytest.importorskip("artemis.sim.loop")
    planners = pytest.importorskip("artemis.sim.planners")
    histories = {}
    for log_name in generated_logs(world_root, SPLIT):
        log = read_log(world_root, SPLIT, log_name)
        scenario = ScenarioRef(str(world_root), SPLIT, log_name, LOOP_START_FRAME, log.map_location)
        for name in LOOP_PLANNERS:
            planner = (
                None
                if name == "expert"
                else planners.build_planner(planners.parse_planner_spec(name), world_root, SPLIT)
            )
            for traffic in ("non_reactive", "reactive"):
                config = loop.LoopConfig(traffic=traffic)
                histories[f"{log_name}_{name}_{traffic}"] = loop.run_rollout(
                    scenario, planner, config, name
                )
    return _score_both(world_root, histories)


def _close(ours: float | None, theirs: float | None, tol: float = TOL) -> bool:
    if ours is None or theirs is None:
        return ours is None and theirs is None
    if math.isinf(ours) or math.isinf(theirs):
        return ours == theirs
    return abs(ours - theirs) <= tol


def _value(statistic: float | bool | None) -> float | None:
    return None if statistic is None else float(statistic)


def _metric_mismatches(rollouts: dict) -> list:
    bad = []
    for name, (_, ours, official) in rollouts.items():
        assert set(official["metrics"]) == {*MULTIPLIERS, *WEIGHTED}, name
        for metric, value in official["metrics"].items():
            if not _close(ours.metrics[metric], value):
                bad.append((name, metric, ours.metrics[metric], value))
            assert official["aggregator"][metric] == value, (name, metric)
        if not _close(ours.score, official["score"]):
            bad.append((name, "score", ours.score, official["score"]))
    return bad


def test_every_metric_and_score_matches(rollouts):
    bad = _metric_mismatches(rollouts)
    assert not bad, bad


def test_simulator_rollouts_match(loop_rollouts):
    bad = _metric_mismatches(loop_rollouts)
    assert not bad, bad
    assert len({(h.planner, h.traffic) for h, _, _ in loop_rollouts.values()}) == 4


def test_statistics_match(rollouts):
    bad = []
    for name, (_, ours, official) in rollouts.items():
        stats = official["statistics"]
        for key in STATISTICS:
            if key not in stats and key.startswith(("ego_total", "expert_total")):
                continue  # no lane holds the expert: the devkit reports the ratio only
            mine = ours.statistics[key]
            theirs = _value(stats[key])
            if not _close(None if math.isinf(mine) else mine, theirs):
                bad.append((name, key, mine, theirs))
    assert not bad, bad


def test_report_matches_the_devkits_series(rollouts):
    for name, (history, ours, official) in rollouts.items():
        stats = official["statistics"]
        report = ours.report
        assert report.at_fault_collisions == stats["number_of_all_at_fault_collisions"], name
        off_s = official["off_drivable_steps"] * history.dt
        assert report.time_off_drivable_area_s == pytest.approx(off_s, abs=1e-6), name
        min_ttc = _value(stats["min_time_to_collision"])
        assert _close(None if math.isinf(report.min_ttc_s) else report.min_ttc_s, min_ttc), name
        jerk = max(abs(stats["max_ego_jerk"]), abs(stats["min_ego_jerk"]))
        assert report.max_abs_jerk == pytest.approx(jerk, abs=TOL), name


def test_rollouts_drive_every_metric_below_one(rollouts):
    """The comparison is not vacuous: each scored metric drops below 1 on some rollout, the
    collision score and the driving direction to both of their lower values."""
    values: dict[str, set[float]] = {}
    for _, _, official in rollouts.values():
        for metric, value in official["metrics"].items():
            values.setdefault(metric, set()).add(round(value, 6))
    for metric, seen in values.items():
        assert min(seen) < 1.0, (metric, seen)
    assert {0.0, 0.5} <= values["no_ego_at_fault_collisions"]
    assert {0.0, 0.5} <= values["driving_direction_compliance"]
    assert any(0.0 < v < 1.0 for v in values["speed_limit_compliance"])
    assert any(0.0 < v < 1.0 for v in values["ego_progress_along_expert_route"])


def test_config_holds_the_devkits_parameters():
    devkit = _devkit("--config")
    metrics, defaults = devkit["metrics"], devkit["defaults"]
    cfg = CLSConfig()
    comfort = cfg.comfort
    pairs = [
        (comfort.max_abs_mag_jerk, metrics["ego_jerk"]["max_abs_mag_jerk"]),
        (comfort.max_abs_lat_accel, metrics["ego_lat_acceleration"]["max_abs_lat_accel"]),
        (comfort.min_lon_accel, metrics["ego_lon_acceleration"]["min_lon_accel"]),
        (comfort.max_lon_accel, metrics["ego_lon_acceleration"]["max_lon_accel"]),
        (comfort.max_abs_lon_jerk, metrics["ego_lon_jerk"]["max_abs_lon_jerk"]),
        (comfort.max_abs_yaw_accel, metrics["ego_yaw_acceleration"]["max_abs_yaw_accel"]),
        (comfort.max_abs_yaw_rate, metrics["ego_yaw_rate"]["max_abs_yaw_rate"]),
        (
            cfg.score_progress_threshold,
            metrics["ego_progress_along_expert_route"]["score_progress_threshold"],
        ),
        (
            cfg.drivable_area_max_violation,
            metrics["drivable_area_compliance"]["max_violation_threshold"],
        ),
        (
            cfg.driving_direction_compliance,
            metrics["driving_direction_compliance"]["driving_direction_compliance_threshold"],
        ),
        (
            cfg.driving_direction_violation,
            metrics["driving_direction_compliance"]["driving_direction_violation_threshold"],
        ),
        (
            cfg.driving_direction_horizon_s,
            metrics["driving_direction_compliance"]["time_horizon"],
        ),
        (cfg.ttc_time_step, metrics["time_to_collision_within_bound"]["time_step_size"]),
        (cfg.ttc_time_horizon, metrics["time_to_collision_within_bound"]["time_horizon"]),
        (cfg.least_min_ttc, metrics["time_to_collision_within_bound"]["least_min_ttc"]),
        (
            cfg.max_overspeed_value_threshold,
            metrics["speed_limit_compliance"]["max_overspeed_value_threshold"],
        ),
        (cfg.min_progress_ratio, metrics["ego_is_making_progress"]["min_progress_threshold"]),
        (cfg.collision_stopped_speed, defaults["collision_stopped_speed"]),
        (cfg.collision_stopped_speed, defaults["track_stopped_speed"]),
        (cfg.ttc_stopped_speed, defaults["ttc_stopped_speed"]),
        (cfg.ahead_angle_deg, defaults["ahead_angle_deg"]),
        (cfg.behind_angle_deg, defaults["behind_angle_deg"]),
        (comfort.accel_window, defaults["accel_window"]),
        (comfort.jerk_window, defaults["jerk_window"]),
        (comfort.yaw_window, defaults["yaw_window"]),
        (comfort.decimals, defaults["decimals"]),
    ]
    for name in ("vru", "vehicle", "object"):
        key = f"max_violation_threshold_{name}"
        pairs.append((getattr(cfg, key), metrics["no_ego_at_fault_collisions"][key]))
    for ours, theirs in pairs:
        assert ours == pytest.approx(theirs), (ours, theirs)
    vehicle = cfg.vehicle
    for key, value in defaults["vehicle"].items():
        assert getattr(vehicle, key) == pytest.approx(value), key
    assert comfort.shift_to_center
    for aggregator in devkit["aggregators"].values():
        weights = dict(aggregator["metric_weights"])
        assert weights.pop("default") == cfg.default_weight
        assert weights == dict(cfg.weights)
        assert aggregator["multiple_metrics"] == list(cfg.multipliers)
    assert np.isclose(sum(dict(cfg.weights).values()), 16.0)
