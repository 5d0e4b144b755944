"""The closed loop (sim/loop.py) on a real generated split: the world rebuilt as the log was
written, the expert and log replay, reactive against non-reactive traffic, latency, and
determinism."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

from artemis.sim.history import RolloutHistory, ScenarioRef
from artemis.sim.latency import Latency
from artemis.sim.loop import LoopConfig, run_rollout
from artemis.sim.planners import PlanQuery, build_planner, parse_planner_spec
from artemis.world.navsim.logs import list_logs, load_log
from artemis.world.scoring.config import VehicleConfig
from artemis.world.scoring.states import AX, HEADING, VX, X, Y
from artemis.world.synthetic.live import LiveWorld

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop_split import FRONT, SPLIT, generate, scenario_refs

FAST = LoopConfig(replan_hz=2.0, horizon_s=6.0)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("closed-loop"))


@pytest.fixture(scope="module")
def scenarios(root: Path) -> list[ScenarioRef]:
    return scenario_refs(root)


class StopPlanner:
    """Plans to stand still where it is: the clearest test of who reacts to the ego."""

    name = "stop"
    needs_sensors = False

    def plan(self, query: PlanQuery) -> np.ndarray:
        return np.zeros((8, 3))


def test_the_world_is_rebuilt_as_the_log_was_written(root: Path) -> None:
    path = list_logs(root, SPLIT)[0]
    frames = load_log(path)
    world = LiveWorld(root, SPLIT, path.stem, cameras=FRONT)
    for k in (0, 7, len(frames) - 1):
        world.run_to_frame(k)
        state, frame = world.ego_state(), frames[k]
        assert np.array_equal(state[[X, Y]], frame["ego2global_translation"][:2])
        assert state[VX] == frame["ego_dynamic_state"][0]
        assert state[AX] == frame["ego_dynamic_state"][2]
        keyframe = world.keyframe(state, world.snapshot())
        assert len(keyframe.agents) == len(frame["anns"]["gt_names"])
        rendered = world.frame(keyframe, frame["token"], root / "rerendered")
        assert rendered["traffic_lights"] == frame["traffic_lights"]
        assert np.array_equal(rendered["driving_command"], frame["driving_command"]) or k > 0
        for cam in FRONT:
            logged = root / "sensor_blobs" / SPLIT / frame["cams"][cam]["data_path"]
            again = root / "rerendered" / rendered["cams"][cam]["data_path"]
            assert logged.read_bytes() == again.read_bytes(), (k, cam)


def test_the_expert_is_the_log_whatever_the_traffic(scenarios: list[ScenarioRef]) -> None:
    scenario = scenarios[0]
    runs = [
        run_rollout(scenario, None, LoopConfig(traffic=t, horizon_s=6.0))
        for t in ("non_reactive", "reactive")
    ]
    assert np.array_equal(runs[0].ego, runs[1].ego)
    assert np.array_equal(runs[0].ego, runs[0].expert)
    frames = load_log(Path(scenario.data_root) / "navsim_logs" / SPLIT / f"{scenario.log_name}.pkl")
    for k in range(0, len(runs[0].times), 5):  # the log's 2 Hz keyframes
        logged = frames[scenario.start_frame + k // 5]["ego2global_translation"][:2]
        assert np.array_equal(runs[0].ego[k, [X, Y]], logged)


def test_log_replay_tracks_the_log_through_the_tracker(scenarios: list[ScenarioRef]) -> None:
    planner = build_planner(parse_planner_spec("log-replay"), Path(), SPLIT)
    for scenario in scenarios[:2]:
        history = run_rollout(scenario, planner, LoopConfig(horizon_s=10.0), "log-replay")
        deviation = np.hypot(*(history.ego[:, [X, Y]] - history.expert[:, [X, Y]]).T)
        assert len(history.plans) == len(history.times) - 1  # 10 Hz, none at the last tick
        assert deviation.max() < 1.0, deviation.max()


def _overlaps(history: RolloutHistory) -> int:
    """Ticks where a vehicle's box overlaps the ego's."""
    vehicle, hits = VehicleConfig(), 0
    for state, frame in zip(history.ego, history.agents):
        h = state[HEADING]
        cx = state[X] + vehicle.rear_axle_to_center * np.cos(h)
        cy = state[Y] + vehicle.rear_axle_to_center * np.sin(h)
        ego = shapely.affinity.rotate(
            shapely.box(
                cx - vehicle.half_length,
                cy - vehicle.half_width,
                cx + vehicle.half_length,
                cy + vehicle.half_width,
            ),
            h,
            origin=(cx, cy),
            use_radians=True,
        )
        for (x, y, _, length, width, _, yaw), kind in zip(frame.boxes, frame.categories):
            if kind != "vehicle" or np.hypot(x - cx, y - cy) > 10:
                continue
            box = shapely.affinity.rotate(
                shapely.box(x - length / 2, y - width / 2, x + length / 2, y + width / 2),
                yaw,
                origin=(x, y),
                use_radians=True,
            )
            hits += ego.intersects(box)
    return hits


def test_reactive_traffic_stops_for_the_ego_logged_traffic_does_not(
    scenarios: list[ScenarioRef],
) -> None:
    config = LoopConfig(replan_hz=2.0, horizon_s=10.0)
    logged = [
        _overlaps(run_rollout(s, StopPlanner(), replace(config, traffic="non_reactive")))
        for s in scenarios
    ]
    assert max(logged) > 0, "no scenario where logged traffic runs into a stopped ego"
    worst = scenarios[int(np.argmax(logged))]
    assert _overlaps(run_rollout(worst, StopPlanner(), config)) == 0


def test_a_plan_takes_effect_after_its_latency(scenarios: list[ScenarioRef]) -> None:
    scenario = scenarios[0]
    base = LoopConfig(replan_hz=2.0, horizon_s=3.0)
    now = run_rollout(scenario, StopPlanner(), base)
    late = run_rollout(scenario, StopPlanner(), replace(base, latency=Latency(0.4)))
    assert [p.t_effective - p.t_request for p in late.plans] == pytest.approx([0.4] * 6)
    replay = run_rollout(
        scenario, build_planner(parse_planner_spec("log-replay"), Path(), SPLIT), base
    )
    # Until 0.4 s the late ego tracks the log's own plan (the plan in force at the start).
    assert np.array_equal(late.ego[:5], replay.ego[:5])
    assert not np.array_equal(late.ego[5:7], replay.ego[5:7])
    assert now.ego[4, VX] < late.ego[4, VX] - 0.1  # the timely ego brakes first
    assert late.ego[-1, VX] < 0.5 and now.ego[-1, VX] < 0.5


def test_measured_latency_is_the_planner_wall_time(scenarios: list[ScenarioRef]) -> None:
    class Slow(StopPlanner):
        def plan(self, query: PlanQuery) -> np.ndarray:
            import time

            time.sleep(0.15)
            return super().plan(query)

    history = run_rollout(
        scenarios[0],
        Slow(),
        LoopConfig(replan_hz=2.0, horizon_s=2.0, latency=Latency(measured=True)),
    )
    assert all(0.15 <= p.latency_s < 1.0 for p in history.plans)


def test_two_runs_give_identical_rollouts(scenarios: list[ScenarioRef], tmp_path: Path) -> None:
    planner = build_planner(parse_planner_spec("constant-turn-rate"), Path(), SPLIT)
    first = run_rollout(scenarios[1], planner, FAST, "constant-turn-rate")
    second = run_rollout(scenarios[1], planner, FAST, "constant-turn-rate")
    assert np.array_equal(first.ego, second.ego)
    assert all(np.array_equal(a.boxes, b.boxes) for a, b in zip(first.agents, second.agents))
    loaded = RolloutHistory.load(first.save(tmp_path / "h.npz"))
    assert np.array_equal(loaded.ego, first.ego) and loaded.lights == first.lights
    assert [p.poses.tolist() for p in loaded.plans] == [p.poses.tolist() for p in first.plans]


def test_a_sensor_planner_sees_the_rendered_scene(scenarios: list[ScenarioRef]) -> None:
    seen = []

    class Looking(StopPlanner):
        needs_sensors = True

        def plan(self, query: PlanQuery) -> np.ndarray:
            scene = query.scene
            images = [scene.camera_image(scene.current_index, cam) for cam in FRONT]
            points = scene.lidar_points()
            velocity, _, command = scene.ego_status()
            seen.append(
                (images[0].shape, points.shape[1], float(velocity[0]), int(command.argmax()))
            )
            assert scene.num_history_frames == 4
            return super().plan(query)

    run_rollout(scenarios[0], Looking(), LoopConfig(replan_hz=2.0, horizon_s=1.0))
    assert len(seen) == 2
    assert seen[0][0] == (360, 640, 3) and seen[0][1] > 1000
    assert seen[1][2] < seen[0][2]  # the ego slows down as planned


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="traffic"):
        LoopConfig(traffic="ghosts")
    with pytest.raises(ValueError, match="replan_hz"):
        LoopConfig(replan_hz=3.0)
    with pytest.raises(ValueError, match="milliseconds"):
        Latency.parse("soon")
    with pytest.raises(ValueError, match=">= 0"):
        Latency.parse("-5")
    assert Latency.parse("measured").measured and Latency.parse("250").fixed_s == 0.25


def test_the_ego_mlp_drives_from_the_ego_status(root: Path, scenarios: list[ScenarioRef]) -> None:
    planner = build_planner(parse_planner_spec("ego-mlp"), root, SPLIT)
    assert planner.name == f"ego-mlp:{SPLIT}" and not planner.needs_sensors
    history = run_rollout(scenarios[0], planner, LoopConfig(replan_hz=2.0, horizon_s=2.0))
    assert len(history.plans) == 4
    assert all(np.isfinite(p.poses).all() and p.poses[-1, 0] > 1.0 for p in history.plans)


def test_along_the_logged_path_a_bundle_plans_as_on_the_logs_own_scenes(
    root: Path, scenarios: list[ScenarioRef]
) -> None:
    """The closed-loop scene (sensors rendered at the tracked pose, ego status from the tracker)
    is the log's scene where the ego stays on the logged path: the demo bundle, asked at every
    call while log replay drives, plans within 15 cm of what it plans open loop (5 cm seen) on the
    log's token of the same frame (the tracker's few-cm error is the only difference)."""
    from artemis.evaluate import bundle_planner
    from artemis.world.navsim.scene import SceneLoader
    from artemis.world.scoring.evaluate import NAVTEST_FILTER
    from artemis.world.scoring.states import to_local

    plan_scenes, _ = bundle_planner(
        Path(__file__).resolve().parents[2] / "bundles" / "artemis-demo"
    )
    asked: list[np.ndarray] = []

    class ReplayAsking(StopPlanner):
        needs_sensors = True

        def plan(self, query: PlanQuery) -> np.ndarray:
            asked.append(np.asarray(plan_scenes([query.scene])[0]))
            return to_local(query.state[[X, Y, HEADING]], query.expert_future)

    scenario = scenarios[0]
    run_rollout(scenario, ReplayAsking(), LoopConfig(replan_hz=2.0, horizon_s=1.5))
    loader = SceneLoader(root, SPLIT, NAVTEST_FILTER)
    path = next(p for p in list_logs(root, SPLIT) if p.stem == scenario.log_name)
    frames = load_log(path)
    assert len(asked) == 3
    for call, closed in enumerate(asked):
        token = str(frames[scenario.start_frame + call]["token"])
        logged = plan_scenes([loader.get_scene(token)])[0]
        assert np.abs(closed - logged)[:, :2].max() < (1e-4 if call == 0 else 0.15), call
