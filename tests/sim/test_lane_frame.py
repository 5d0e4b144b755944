"""The lane-frame instrument (sim/lane_frame.py) and its place in every rollout: offsets and
heading errors against the route's lane centre, the drift curve and the departure side; the
ego-status probes; and the sensors-only planner held to the scene it is given."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from artemis.sim.history import PlanRecord, ScenarioRef
from artemis.sim.lane_frame import LaneFrame, lane_record, plan_pose_global
from artemis.sim.loop import LoopConfig, run_rollout
from artemis.sim.metrics import score_rollout
from artemis.sim.planners import PlannerSpec, PlanQuery, build_planner
from artemis.sim.report import DRIFT_CALLS, drift_curves
from artemis.world.scoring.states import HEADING, STATE_SIZE, X, Y

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop_split import generate, scenario_refs

DEMO = Path(__file__).resolve().parents[2] / "bundles" / "artemis-demo"
FAST = LoopConfig(replan_hz=2.0, horizon_s=6.0, traffic="non_reactive")


def test_offsets_and_heading_errors_on_a_bend() -> None:
    angles = np.linspace(0.0, math.pi / 2, 200)  # a quarter circle of radius 50 m, turning left
    frame = LaneFrame(np.stack([50 * np.sin(angles), 50 * (1 - np.cos(angles))], axis=1))
    at = frame.locate(np.array([0.0, 1.5, 0.1]))
    assert at.offset_m == pytest.approx(1.5, abs=1e-3)  # left of the lane: positive
    assert at.heading_error_rad == pytest.approx(0.1, abs=0.01)
    # halfway round: 2 m outside the bend is to the right
    h = math.pi / 4
    outside = np.array([52 * math.sin(h), 50 - 52 * math.cos(h), h - 0.2])
    point = frame.locate(outside)
    assert point.offset_m == pytest.approx(-2.0, abs=1e-3)
    assert point.heading_error_rad == pytest.approx(-0.2, abs=0.01)
    assert point.s == pytest.approx(50 * h, abs=0.05)


def test_projection_stays_near_the_previous_one() -> None:
    # a path that comes back 3 m beside itself: without the window the return leg would win
    out = np.stack([np.linspace(0, 100, 101), np.zeros(101)], axis=1)
    back = np.stack([np.linspace(100, 0, 101), np.full(101, 3.0)], axis=1)
    frame = LaneFrame(np.vstack([out, back]))
    pose = np.array([50.0, 2.0, 0.0])
    assert frame.locate(pose, near=50.0).offset_m == pytest.approx(2.0)
    assert frame.locate(pose, near=150.0).offset_m == pytest.approx(1.0)  # right of the return


def test_a_plan_pose_is_made_global_in_the_origin_frame() -> None:
    poses = np.zeros((8, 3))
    poses[-1] = (10.0, 1.0, 0.2)
    out = plan_pose_global(np.array([5.0, 5.0, math.pi / 2]), poses)
    np.testing.assert_allclose(out, [4.0, 15.0, math.pi / 2 + 0.2], atol=1e-12)


def test_lane_record_reads_the_ego_and_its_plan_at_every_call() -> None:
    frame = LaneFrame(np.stack([np.linspace(0, 200, 201), np.zeros(201)], axis=1))
    ego = np.zeros((11, STATE_SIZE))
    ego[:, X] = np.arange(11.0)
    ego[:, Y] = -0.1 * np.arange(11)  # drifting right
    plan = np.zeros((8, 3))
    plan[:, 0] = np.arange(1, 9) * 5.0
    plan[-1, 1] = 0.5  # its 4 s pose 0.5 m left of the ego's heading line
    plans = [PlanRecord(0.0, 0.0, 0.0, plan), PlanRecord(0.5, 0.5, 0.0, plan)]
    record = lane_record(frame, ego, np.arange(11) * 0.1, plans)
    assert record["ego_offset_m"] == pytest.approx([0.0, -0.5])
    assert record["plan_offset_m"] == pytest.approx([0.5, 0.0])
    assert len(record["tick_offset_m"]) == 11


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory) -> list[ScenarioRef]:
    return scenario_refs(generate(tmp_path_factory.mktemp("lane-frame")))


class HoldLine:
    """Drives straight along its own heading, whatever the road does: it leaves a bend."""

    name = "hold-line"
    needs_sensors = False

    def plan(self, query: PlanQuery) -> np.ndarray:
        speed = max(float(query.state[3]), 5.0)
        poses = np.zeros((8, 3))
        poses[:, 0] = np.arange(1, 9) * 0.5 * speed
        return poses


def test_every_rollout_records_its_lane_frame(scenarios: list[ScenarioRef]) -> None:
    scenario = scenarios[0]
    expert = run_rollout(scenario, None, FAST)
    lanes = expert.meta["lane_frame"]
    assert len(lanes["tick_offset_m"]) == len(expert.times)
    assert max(abs(x) for x in lanes["tick_offset_m"]) < 0.05  # the log drives the lane centre
    assert lanes["call_t"] == []
    shifted = expert.ego[0].copy()
    h = shifted[HEADING]
    shifted[X] -= 0.8 * math.sin(h)
    shifted[Y] += 0.8 * math.cos(h)
    rollout = run_rollout(scenario, HoldLine(), FAST, "hold-line", start_state=shifted)
    lanes = rollout.meta["lane_frame"]
    assert lanes["ego_offset_m"][0] == pytest.approx(0.8, abs=0.02)
    assert len(lanes["call_t"]) == len(rollout.plans) == len(lanes["plan_offset_m"])
    np.testing.assert_allclose(rollout.ego[0], shifted)


def test_the_summary_has_the_drift_curve_and_the_departure(scenarios: list[ScenarioRef]) -> None:
    rows = []
    for scenario in scenarios[:3]:
        history = run_rollout(scenario, HoldLine(), LoopConfig(replan_hz=2.0, horizon_s=12.0))
        score = score_rollout(history)
        report = score.to_dict()["report"]
        if report["first_off_drivable_s"] is not None:
            assert report["off_side"] in ("left", "right")
            assert report["off_drivable_departures"] >= 1
            assert report["last_off_drivable_s"] >= report["first_off_drivable_s"]
        else:
            assert report["off_side"] is None and report["last_off_drivable_s"] is None
        rows.append({"layout": scenario.layout, "meta": history.meta, "report": report})
    drift = drift_curves(rows)
    assert drift["all"]["scenarios"] == 3
    first = drift["all"]["calls"]["1"]
    assert first["n"] == 3
    assert first["abs_offset_m_p90"] >= first["abs_offset_m_mean"] >= 0.0
    assert set(drift["all"]["calls"]) == {str(c) for c in DRIFT_CALLS}


class StatusRecorder(HoldLine):
    """Holds its line and records the ego status each call is given."""

    def __init__(self) -> None:
        self.seen: list[list[float]] = []

    def plan(self, query: PlanQuery) -> np.ndarray:
        frame = query.scene.frames[query.scene.current_index]
        self.seen.append([float(v) for v in frame["ego_dynamic_state"]])
        return super().plan(query)


@pytest.mark.parametrize("mode", ["live", "zero", "frozen", "no-acceleration"])
def test_the_ego_status_probes(scenarios: list[ScenarioRef], mode: str) -> None:
    recorder = StatusRecorder()
    run_rollout(scenarios[0], recorder, LoopConfig(replan_hz=2.0, horizon_s=4.0, ego_status=mode))
    seen = np.array(recorder.seen)
    assert len(seen) == 8
    if mode == "zero":
        assert not seen.any()
    elif mode == "frozen":
        assert (seen == seen[0]).all() and seen[0, 0] > 0
    elif mode == "no-acceleration":
        assert not seen[:, 2:].any() and len(set(seen[:, 0])) > 1
    else:
        assert len({tuple(row) for row in seen}) > 1  # the status follows the ego


def test_an_unknown_status_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="ego_status"):
        LoopConfig(ego_status="made-up")


def _privileged() -> np.ndarray:
    raise AssertionError("a sensors-only planner asked for PDM-Closed's privileged plan")


class Blinded:
    """Plans each call twice: as given, and with every privileged field poisoned."""

    needs_sensors = True
    name = "blinded"

    def __init__(self, planner) -> None:
        self.planner, self.calls = planner, 0

    def plan(self, query: PlanQuery) -> np.ndarray:
        given = self.planner.plan(query)
        blind = PlanQuery(query.scene, np.full(11, np.nan), None, _privileged)
        np.testing.assert_array_equal(self.planner.plan(blind), given)
        self.calls += 1
        return given


def test_the_sensors_only_bundle_plans_from_the_scene_alone(
    scenarios: list[ScenarioRef],
) -> None:
    """A sensors-only row reads only what POST /plan receives: the scene, never the
    privileged state the loop hands the references (true state, logged future, PDM-Closed)."""
    scenario = scenarios[0]
    root = Path(scenario.data_root)
    planner = Blinded(build_planner(PlannerSpec("bundle", str(DEMO)), root, scenario.split))
    run_rollout(scenario, planner, LoopConfig(replan_hz=2.0, horizon_s=3.0), "blinded")
    assert planner.calls == 6


def test_along_the_logged_path_the_loop_status_is_the_logs(scenarios: list[ScenarioRef]) -> None:
    """The loop builds the ego status from the ego's state as the log writer does: along the
    log's own states every frame's velocity, acceleration and lateral acceleration (v x yaw
    rate there, v² x curvature in the writer: the same number to rounding) are the log's."""
    from artemis.world.navsim.logs import list_logs, load_log
    from artemis.world.synthetic.live import LiveWorld

    root = Path(scenarios[0].data_root)
    path = list_logs(root, scenarios[0].split)[0]
    frames = load_log(path)
    world = LiveWorld(root, scenarios[0].split, path.stem)
    for k in range(0, len(frames), 3):
        world.run_to_frame(k)
        frame = world.frame(world.keyframe(world.ego_state(), world.snapshot()), "t", None)
        np.testing.assert_allclose(
            frame["ego_dynamic_state"], frames[k]["ego_dynamic_state"], rtol=1e-12, atol=1e-12
        )


def test_plan_headings_along_the_path() -> None:
    from artemis.sim.tracking import headings_along_path

    poses = np.zeros((8, 3))
    poses[:, 0] = np.arange(1, 9) * 2.0
    poses[:, 1] = np.arange(1, 9) * 2.0  # 45° left, headings given as straight ahead
    out = headings_along_path(poses)
    np.testing.assert_allclose(out[:, 2], math.pi / 4)
    np.testing.assert_array_equal(out[:, :2], poses[:, :2])
    standing = headings_along_path(np.full((8, 3), 0.3))
    np.testing.assert_allclose(standing[1:, 2], 0.3)  # poses that do not move keep theirs
    with pytest.raises(ValueError, match="plan_headings"):
        LoopConfig(plan_headings="sideways")
