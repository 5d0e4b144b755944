"""Closed-loop rollout throughput: simulated seconds per wall second of one worker, and where
the time goes (world, sensor rendering, planner, tracker), for the demo bundle in process at
2 Hz and 10 Hz replanning and over HTTP (``POST /plan`` through the SDK) at 2 Hz.

Each setting drives the same scenarios of a small generated split (3 logs, the three front
cameras) for 15 s of reactive traffic. JSON to ``bench/results/closed_loop.json``.

    .venv/bin/python bench/bench_closed_loop.py [--scenarios 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "tests" / "sim"))
sys.path.insert(0, str(ROOT / "tests" / "e2e"))

from closed_loop_split import generate, scenario_refs  # noqa: E402
from results_io import emit, machine  # noqa: E402
from service_server import ServerProcess  # noqa: E402

from artemis.sim.loop import LoopConfig, run_rollout  # noqa: E402
from artemis.sim.planners import build_planner, parse_planner_spec  # noqa: E402

DEMO = ROOT / "bundles" / "artemis-demo"


def measure(planner, scenarios, loop: LoopConfig, name: str) -> dict:
    wall, simulated, parts, calls = 0.0, 0.0, {}, 0
    for scenario in scenarios:
        history = run_rollout(scenario, planner, loop, name)
        wall += history.meta["wall_s"]
        simulated += history.meta["simulated_s"]
        calls += len(history.plans)
        for part, seconds in history.meta["wall_s_by_part"].items():
            parts[part] = parts.get(part, 0.0) + seconds
    return {
        "replan_hz": loop.replan_hz,
        "rollouts": len(scenarios),
        "simulated_s": simulated,
        "wall_s": wall,
        "simulated_s_per_wall_s": simulated / wall,
        "planner_calls": calls,
        "ms_per_planner_call": {k: v / calls * 1e3 for k, v in parts.items() if k != "world"},
        "wall_share_by_part": {k: v / wall for k, v in parts.items()},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "closed_loop.json")
    args = p.parse_args(argv)
    record = machine(note_bench="one worker; reactive traffic; 15 s per rollout")
    with tempfile.TemporaryDirectory() as tmp:
        root = generate(Path(tmp) / "data")
        scenarios = scenario_refs(root)[: args.scenarios]
        loop = LoopConfig(horizon_s=15.0, traffic="reactive")
        bundle = build_planner(parse_planner_spec(f"bundle:{DEMO}"), root, "cl")
        settings = {
            "bundle in process, 2 Hz": measure(
                bundle, scenarios, replace(loop, replan_hz=2.0), "bundle"
            ),
            "bundle in process, 10 Hz": measure(bundle, scenarios, loop, "bundle"),
        }
        server = ServerProcess(DEMO, Path(tmp) / "server.log")
        try:
            server.wait_ready()
            time.sleep(1.0)
            url = build_planner(parse_planner_spec(f"url:{server.url}"), root, "cl")
            settings["POST /plan over HTTP, 2 Hz"] = measure(
                url, scenarios, replace(loop, replan_hz=2.0), "url"
            )
        finally:
            server.stop()
    result = {
        "what": "closed-loop rollout throughput of the demo bundle, by replanning rate and path",
        "command": "python bench/bench_closed_loop.py --scenarios " + str(args.scenarios),
        "machine": record,
        "settings": settings,
    }
    emit(result, args.out, headline="settings")
    return 0


if __name__ == "__main__":
    sys.exit(main())
