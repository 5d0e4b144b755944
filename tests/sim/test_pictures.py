"""Pictures of closed-loop rollouts (sim/pictures.py, sim/charts.py, sim/infractions.py) and
``artemis sim picture``, on real rollouts of a small generated split."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from artemis.sim.charts import LATENCY_PX, SCATTER_PX, latency_curve, pdms_cls_scatter
from artemis.sim.cli import main
from artemis.sim.history import RolloutHistory, ScenarioRef
from artemis.sim.infractions import find_infractions
from artemis.sim.latency import Latency
from artemis.sim.loop import LoopConfig, run_rollout
from artemis.sim.metrics import rollout_map, score_rollout
from artemis.sim.pictures import (
    FRAME_PX,
    PictureError,
    RolloutScene,
    animation_ticks,
    filmstrip_size,
    write_animation,
    write_filmstrip,
)
from artemis.sim.planners import build_planner, parse_planner_spec
from artemis.sim.runner import RunSpec, execute, prepare_run
from artemis.world.scenarios import list_closed_loop
from artemis.world.scoring.states import HEADING, X, Y, to_global
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT, SEED, LOGS = "pic", 77, 2
LATENCY_S = 0.4


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory) -> list[ScenarioRef]:
    root = tmp_path_factory.mktemp("pictures")
    list(generate_split(root, SPLIT, LOGS, SEED, WorldConfig(), sensors=False))
    return [
        ScenarioRef(
            str(root), SPLIT, s.log_name, s.start_frame, s.map_location, s.layout, s.manoeuvre
        )
        for s in list_closed_loop(root, SPLIT)
    ]


@pytest.fixture(scope="module")
def signalled(scenarios: list[ScenarioRef]) -> ScenarioRef:
    """A start before a signalled junction, where driving straight on breaks rules."""
    chosen = [
        s for s in list_closed_loop(Path(scenarios[0].data_root), SPLIT) if "red_light" in s.events
    ]
    assert chosen, "the split has no red-light scenario"
    return next(s for s in scenarios if s.scenario_id == chosen[0].scenario_id)


@pytest.fixture(scope="module")
def cv_history(signalled: ScenarioRef) -> RolloutHistory:
    """Constant velocity at 2 Hz with 400 ms of latency: plans pending, then in force."""
    planner = build_planner(parse_planner_spec("constant-velocity"), Path(), SPLIT)
    loop = LoopConfig(replan_hz=2.0, horizon_s=12.0, latency=Latency.parse(LATENCY_S * 1000))
    return run_rollout(signalled, planner, loop, "constant-velocity")


@pytest.fixture(scope="module")
def expert_history(scenarios: list[ScenarioRef]) -> RolloutHistory:
    return run_rollout(scenarios[0], None, LoopConfig(horizon_s=15.0), "expert")


def test_infractions_are_the_ticks_the_report_counts(cv_history: RolloutHistory) -> None:
    found = find_infractions(cv_history, rollout_map(cv_history))
    score = score_rollout(cv_history)
    kinds = [e.kind for e in found.events]
    assert kinds, "the rollout under test should break some rule"
    assert kinds.count("collision") == score.report.at_fault_collisions
    assert kinds.count("red_light") == score.report.red_light_runs
    assert found.off_drivable.sum() * cv_history.dt == pytest.approx(
        score.report.time_off_drivable_area_s
    )
    against = score.metrics["driving_direction_compliance"] < 1.0
    assert found.against_traffic.any() == against
    assert all(0 <= e.tick < len(cv_history.times) for e in found.events)
    assert [e.tick for e in found.events] == sorted(e.tick for e in found.events)


def test_the_plan_in_force_and_the_pending_one(cv_history: RolloutHistory) -> None:
    scene = RolloutScene(cv_history)
    first, second = scene.plans[0], scene.plans[1]
    assert (first.t_request, first.t_effective) == pytest.approx((0.0, LATENCY_S))
    assert scene.plans_at(scene.tick_at(0.2)) == (None, first)  # the log's own plan until 0.4 s
    assert scene.plans_at(scene.tick_at(0.4)) == (first, None)
    assert scene.plans_at(scene.tick_at(0.6)) == (first, second)  # asked at 0.5, in at 0.9
    assert scene.plans_at(scene.tick_at(0.9))[0] is second
    line = scene.plan_line(second)
    origin = cv_history.ego[scene.tick_at(second.t_request), [X, Y, HEADING]]
    assert np.allclose(line[0], origin[:2])
    assert np.allclose(line[1:], to_global(origin, second.poses)[:, :2])


def test_animation_of_a_15_s_rollout(expert_history: RolloutHistory, tmp_path: Path) -> None:
    out = write_animation(expert_history, tmp_path / "expert.gif")
    ticks = animation_ticks(len(expert_history.times))
    assert len(expert_history.times) == 151 and len(ticks) == 76 and ticks[-1] == 150
    assert out.stat().st_size < 3e6
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.size == (FRAME_PX, FRAME_PX)
        assert gif.n_frames == len(ticks)
        assert gif.info["duration"] == 200  # every 2nd tick at 10 Hz: simulated time
        gif.seek(gif.n_frames - 1)
        assert len(np.unique(np.asarray(gif.convert("RGB")).reshape(-1, 3), axis=0)) > 8


def test_filmstrip(cv_history: RolloutHistory, tmp_path: Path) -> None:
    scene = RolloutScene(cv_history)
    out = write_filmstrip(cv_history, tmp_path / "strip.png", scene=scene)
    with Image.open(out) as png:
        assert png.size == filmstrip_size(5, lane_strip=True)
    chosen = write_filmstrip(cv_history, tmp_path / "four.png", times=[0, 3, 6, 12], scene=scene)
    with Image.open(chosen) as png:
        assert png.size == filmstrip_size(4, lane_strip=True)
    with pytest.raises(PictureError, match="4 to 8 panels"):
        write_filmstrip(cv_history, tmp_path / "x.png", panels=2, scene=scene)
    with pytest.raises(PictureError, match="outside the rollout"):
        write_filmstrip(cv_history, tmp_path / "x.png", times=[0, 3, 6, 30], scene=scene)
    with pytest.raises(PictureError, match="ffmpeg"):
        write_animation(cv_history, tmp_path / "x.mp4", scene=scene)


def test_charts(tmp_path: Path) -> None:
    points = [
        ("expert", 0.97, 0.96, 0.93, 0.98),
        ("constant-velocity", 0.75, 0.42, 0.35, 0.5),
        ("pdm-closed", 0.91, 0.88, 0.84, 0.92),
    ]
    scatter = pdms_cls_scatter(points, tmp_path / "scatter.png", note="Spearman rho 1.0")
    curve = [(0, 0.62, 0.56, 0.68), (200, 0.57, 0.5, 0.63), (800, 0.38, 0.31, 0.45)]
    latency = latency_curve(
        curve, tmp_path / "latency.png", second=[(35, 0.61, 0.55, 0.67)], marks={"paper": 415}
    )
    for path, size in ((scatter, SCATTER_PX), (latency, LATENCY_PX)):
        with Image.open(path) as png:
            assert png.size == size
    with pytest.raises(PictureError, match="does not hold"):
        pdms_cls_scatter([("x", 0.5, 0.6, 0.61, 0.7)], tmp_path / "bad.png")
    with pytest.raises(PictureError, match="not a score"):
        latency_curve([(0, 62.0, 56.0, 68.0)], tmp_path / "bad.png")
    with pytest.raises(PictureError, match="no planners"):
        pdms_cls_scatter([], tmp_path / "bad.png")


def _run(out: Path, scenario: ScenarioRef, histories: bool) -> None:
    spec = RunSpec(
        parse_planner_spec("constant-velocity"),
        LoopConfig(replan_hz=2.0, horizon_s=4.0),
        save_histories=histories,
    )
    rows = execute(prepare_run(out, spec, [scenario], ["reactive"]), spec, out)
    assert [row["status"] for row in rows] == ["ok"]


def test_cli_picture(
    signalled: ScenarioRef, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    _run(run, signalled, histories=True)
    base = ["picture", "--run", str(run), "--scenario", signalled.scenario_id]
    gif, png = tmp_path / "out" / "r.gif", tmp_path / "out" / "r.png"
    assert main([*base, "--traffic", "reactive", "--out", str(gif), "--every", "4"]) == 0
    with Image.open(gif) as image:
        assert image.n_frames == len(animation_ticks(41, 4))
    assert main([*base, "--out", str(png), "--filmstrip", "--times", "0,1,2,4"]) == 0
    with Image.open(png) as image:
        assert image.size == filmstrip_size(4, lane_strip=True)
    capsys.readouterr()

    def error(*argv: str) -> str:
        assert main(list(argv)) == 2
        return capsys.readouterr().err

    unknown = error("picture", "--run", str(run), "--scenario", "nope@000", "--out", str(gif))
    assert "no rollout of scenario 'nope@000'" in unknown and signalled.scenario_id in unknown
    assert "no rollout" in error(*base, "--traffic", "non_reactive", "--out", str(gif))
    assert "not a run folder" in error(
        "picture", "--run", str(tmp_path), "--scenario", "x", "--out", str(gif)
    )
    assert "filmstrip is written as .png" in error(*base, "--out", str(gif), "--filmstrip")
    assert "ffmpeg" in error(*base, "--out", str(tmp_path / "r.mp4"))
    failed = {"scenario_id": "bad@000", "traffic": "reactive", "status": "failed", "reason": "boom"}
    (run / "rollouts" / "bad@000__reactive.json").write_text(json.dumps(failed))
    assert "the rollout failed (boom)" in error(*base[:-1], "bad@000", "--out", str(gif))
    bare = tmp_path / "bare"
    _run(bare, signalled, histories=False)
    message = error("picture", "--run", str(bare), "--scenario", signalled.scenario_id,
                    "--out", str(gif))  # fmt: skip
    assert "--no-histories" in message
