"""Many rollouts (sim/runner.py, sim/cli.py): results written as each finishes, resumed runs,
failures that stay in their scenario, a process pool giving what one process gives, a real
service driven over HTTP, and bad input refused before anything runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from artemis.sim.cli import main as sim_main
from artemis.sim.history import RolloutHistory
from artemis.sim.loop import LoopConfig
from artemis.sim.planners import PlannerSpecError, parse_planner_spec
from artemis.sim.runner import (
    RolloutTask,
    RunFolderError,
    RunSpec,
    execute,
    prepare_run,
    read_results,
    result_path,
    run_task,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))

from closed_loop_split import SPLIT, generate, scenario_refs
from service_server import ServerProcess, free_port

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "bundles" / "artemis-demo"
SHORT = LoopConfig(replan_hz=2.0, horizon_s=3.0)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return generate(tmp_path_factory.mktemp("closed-loop-runs"))


def _spec(planner: str, loop: LoopConfig = SHORT) -> RunSpec:
    return RunSpec(parse_planner_spec(planner), loop)


def test_a_run_writes_each_rollout_and_resumes(root: Path, tmp_path: Path) -> None:
    scenarios = scenario_refs(root)[:2]
    spec = _spec("constant-velocity")
    todo = prepare_run(tmp_path, spec, scenarios, ["non_reactive", "reactive"])
    assert len(todo) == 4
    rows = execute(todo[:3], spec, tmp_path)
    assert [r["status"] for r in rows] == ["ok"] * 3
    left = prepare_run(tmp_path, spec, scenarios, ["non_reactive", "reactive"])
    assert left == todo[3:]
    result_path(tmp_path, todo[0]).unlink()
    assert len(prepare_run(tmp_path, spec, scenarios, ["non_reactive", "reactive"])) == 2
    saved = RolloutHistory.load(result_path(tmp_path, todo[1]).with_suffix(".npz"))
    assert saved.planner == "constant-velocity" and len(saved.times) == 31
    with pytest.raises(RunFolderError, match="planner"):
        prepare_run(tmp_path, _spec("constant-turn-rate"), scenarios, ["reactive"])


def test_a_failing_planner_fails_its_scenario_only(root: Path, tmp_path: Path) -> None:
    scenarios = scenario_refs(root)[:1]
    dead = f"url:http://127.0.0.1:{free_port()}"
    spec = RunSpec(parse_planner_spec(dead), SHORT, timeout_s=2.0)
    (task,) = prepare_run(tmp_path, spec, scenarios, ["reactive"])
    row = run_task(task, spec, tmp_path)
    assert row["status"] == "failed" and "Connect" in row["reason"]
    assert json.loads(result_path(tmp_path, task).read_text())["status"] == "failed"


def test_a_process_pool_gives_what_one_process_gives(root: Path, tmp_path: Path) -> None:
    scenarios = scenario_refs(root)[:2]
    spec = _spec("constant-turn-rate")
    local = execute(
        prepare_run(tmp_path / "a", spec, scenarios, ["reactive"]), spec, tmp_path / "a"
    )
    pool = execute(
        prepare_run(tmp_path / "b", spec, scenarios, ["reactive"]),
        spec,
        tmp_path / "b",
        workers=2,
        engine="process",
    )
    by_id = {r["scenario_id"]: r for r in pool}
    for row in local:
        assert row["metrics"] == by_id[row["scenario_id"]]["metrics"]
        a = RolloutHistory.load(
            result_path(
                tmp_path / "a",
                RolloutTask(
                    next(s for s in scenarios if s.scenario_id == row["scenario_id"]), "reactive"
                ),
            ).with_suffix(".npz")
        )
        b = RolloutHistory.load(tmp_path / "b" / "rollouts" / f"{row['scenario_id']}__reactive.npz")
        assert np.array_equal(a.ego, b.ego)


def test_bad_planners_are_refused_before_anything_runs(root: Path, tmp_path: Path, capsys) -> None:
    for spec, message in (
        ("teleport", "unknown planner"),
        ("bundle:/nowhere", "no such folder"),
        ("url:ftp://x", "not an http"),
        ("constant-velocity:3", "takes no argument"),
        (f"url:http://127.0.0.1:{free_port()}", "cannot reach the service at"),
    ):
        out = tmp_path / spec.replace("/", "_").replace(":", "_")
        code = sim_main(
            ["run", "--data", str(root), "--split", SPLIT, "--planner", spec, "--out", str(out)]
        )
        assert code == 2, spec
        assert message in capsys.readouterr().err, spec
        assert not out.exists(), spec
    with pytest.raises(PlannerSpecError):
        parse_planner_spec("checkpoint:/no/such.pt")


def test_a_url_planner_without_the_sdk_is_refused_clearly(
    root: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setitem(sys.modules, "artemis_client", None)  # as if not installed
    out = tmp_path / "run"
    spec = f"url:http://127.0.0.1:{free_port()}"
    code = sim_main(
        ["run", "--data", str(root), "--split", SPLIT, "--planner", spec, "--out", str(out)]
    )
    assert code == 2 and "SDK, which is not installed" in capsys.readouterr().err
    assert not out.exists()


def test_cli_lists_draws_and_runs(root: Path, tmp_path: Path, capsys) -> None:
    assert sim_main(["scenarios", "--data", str(root), "--split", SPLIT, "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed and {"scenario_id", "layout", "manoeuvre"} <= set(listed[0])
    args = ["--data", str(root), "--split", SPLIT, "--scenarios", "2", "--seed", "1"]
    run = [*args, "--planner", "expert", "--out", str(tmp_path), "--horizon-s", "4"]
    assert sim_main(["run", *run]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["traffic"]) == {"non_reactive", "reactive"}
    assert summary["traffic"]["reactive"]["scenarios"] == 2
    assert sim_main(["run", *run]) == 0
    assert "4 already done, 0 to run" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        sim_main(["run", *args, "--planner", "expert", "--out", str(tmp_path), "--traffic", "x"])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = ServerProcess(DEMO, tmp_path_factory.mktemp("sim-server") / "server.log")
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()


def test_the_service_drives_over_http_like_the_bundle_in_process(
    root: Path, server: ServerProcess, tmp_path: Path
) -> None:
    scenarios = scenario_refs(root)[:1]
    rows = {}
    for planner in (f"url:{server.url}", f"bundle:{DEMO}"):
        spec = _spec(planner, LoopConfig(replan_hz=2.0, horizon_s=2.0))
        out = tmp_path / planner.split(":")[0]
        (row,) = execute(prepare_run(out, spec, scenarios, ["reactive"]), spec, out)
        assert row["status"] == "ok", row.get("reason")
        rows[planner.split(":")[0]] = RolloutHistory.load(next(out.glob("rollouts/*.npz")))
    url, bundle = rows["url"], rows["bundle"]
    assert len(url.plans) == 4
    for a, b in zip(url.plans, bundle.plans):
        assert np.abs(a.poses - b.poses).max() < 1e-3
    assert all(p.latency_s == 0 for p in url.plans)
    assert len(url.meta["planner_call_wall_s"]) == 4
    assert all(w > 0 for w in url.meta["planner_call_wall_s"])


def test_several_rollouts_share_one_server(
    root: Path, server: ServerProcess, tmp_path: Path
) -> None:
    scenarios = scenario_refs(root)[:2]
    spec = _spec(f"url:{server.url}", LoopConfig(replan_hz=2.0, horizon_s=2.0))
    todo = prepare_run(tmp_path, spec, scenarios, ["non_reactive", "reactive"])
    rows = execute(todo, spec, tmp_path, workers=2, engine="process")
    assert [r["status"] for r in rows] == ["ok"] * 4, [r.get("reason") for r in rows]
    assert all(len(r["planner_call_wall_s"]) == 4 for r in rows)


def test_a_service_that_dies_mid_run_fails_the_rest_cleanly(root: Path, tmp_path: Path) -> None:
    server = ServerProcess(DEMO, tmp_path / "dying.log")
    try:
        server.wait_ready()
        scenarios = scenario_refs(root)[:3]
        spec = RunSpec(
            parse_planner_spec(f"url:{server.url}"),
            LoopConfig(replan_hz=2.0, horizon_s=2.0),
            timeout_s=5.0,
        )
        todo = prepare_run(tmp_path / "run", spec, scenarios, ["reactive"])
        done: list[dict] = []

        def kill_after_first(row: dict) -> None:
            done.append(row)
            if len(done) == 1:
                server.process.kill()
                server.process.wait(timeout=10)

        rows = execute(todo, spec, tmp_path / "run", progress=kill_after_first)
    finally:
        server.stop()
    assert rows[0]["status"] == "ok"
    assert [r["status"] for r in rows[1:]] == ["failed", "failed"]
    assert all(r["reason"] for r in rows[1:])
    assert len(read_results(tmp_path / "run")) == 3


def test_ray_runs_the_rollouts_like_one_process(root: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is the sim extra; pip install 'artemis-planner[sim]'")
    scenarios = scenario_refs(root)[:2]
    spec = _spec("constant-velocity")
    local = execute(
        prepare_run(tmp_path / "a", spec, scenarios, ["reactive"]), spec, tmp_path / "a"
    )
    on_ray = execute(
        prepare_run(tmp_path / "b", spec, scenarios, ["reactive"]),
        spec,
        tmp_path / "b",
        workers=2,
        engine="ray",
    )
    assert sorted(r["scenario_id"] for r in on_ray) == sorted(r["scenario_id"] for r in local)
    by_id = {r["scenario_id"]: r for r in on_ray}
    assert all(row["metrics"] == by_id[row["scenario_id"]]["metrics"] for row in local)
    assert len(list((tmp_path / "b" / "rollouts").glob("*.json"))) == 2
