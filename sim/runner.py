"""Many rollouts, each independent: in this process, on a process pool, or on Ray.

A run folder holds ``run.json`` (what is simulated: the planner, the loop, the scenarios) and
one result per rollout under ``rollouts/``, written atomically as each finishes: its score, or
``failed`` with the reason (a planner that raises, a service that dies or times out). A rerun
with the same ``run.json`` skips every rollout that has a result; a different run into the
same folder is refused. Workers build their planner once. Ray (the engine nuPlan and the
NAVSIM devkit use for their workers) is the default for ``workers > 1`` when it is installed
(the ``sim`` extra); ``--ray-address`` joins a cluster instead of starting a local Ray.
"""

from __future__ import annotations

import json
import os
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from artemis.core.parallel import ray_available, run_tasks
from artemis.sim.history import ScenarioRef
from artemis.sim.loop import TRAFFIC, LoopConfig, run_rollout
from artemis.sim.planners import PlannerSpec, build_planner

RUN_JSON = "run.json"
ROLLOUTS = "rollouts"


class RunFolderError(ValueError):
    """The output folder holds a different run."""


@dataclass(frozen=True)
class RolloutTask:
    scenario: ScenarioRef
    traffic: str

    @property
    def key(self) -> str:
        return f"{self.scenario.scenario_id}__{self.traffic}"


@dataclass(frozen=True)
class RunSpec:
    """Everything a worker needs besides its task."""

    planner: PlannerSpec
    loop: LoopConfig
    api_key: str | None = None
    timeout_s: float = 30.0
    save_histories: bool = True


def result_path(out: Path, task: RolloutTask) -> Path:
    return Path(out) / ROLLOUTS / f"{task.key}.json"


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    tmp.replace(path)


def prepare_run(
    out: Path, spec: RunSpec, scenarios: Sequence[ScenarioRef], traffic: Sequence[str]
) -> list[RolloutTask]:
    """Write or check ``run.json``; the tasks still to do (those without a result)."""
    bad = [t for t in traffic if t not in TRAFFIC]
    if bad:
        raise ValueError(f"traffic {bad}: each one of {TRAFFIC}")
    description = {
        "planner": spec.planner.text,
        "loop": {k: v for k, v in spec.loop.to_dict().items() if k != "traffic"},
        "traffic": list(traffic),
        "scenarios": [asdict(s) for s in scenarios],
    }
    description = json.loads(json.dumps(description))  # as it reads back (tuples are lists)
    out = Path(out)
    path = out / RUN_JSON
    if path.exists():
        previous = json.loads(path.read_text())
        if spec.planner.same_as(str(previous.get("planner"))):
            previous["planner"] = description["planner"]
        if previous != description:
            changed = sorted(k for k in description if previous.get(k) != description[k])
            raise RunFolderError(
                f"{out} holds another run (its {', '.join(changed)} differ); resume it with the "
                "same arguments or use another --out"
            )
    else:
        _write_json(path, description)
    tasks = [RolloutTask(s, t) for s in scenarios for t in traffic]
    return [task for task in tasks if not result_path(out, task).exists()]


_PLANNERS: dict[str, Any] = {}


def _planner(spec: RunSpec, data_root: Path, split: str) -> Any:
    """This worker's planner, built once (``None``: the expert)."""
    if spec.planner.kind == "expert":
        return None
    key = f"{spec.planner.text}|{data_root}|{split}"
    if key not in _PLANNERS:
        _PLANNERS[key] = build_planner(spec.planner, data_root, split, spec.api_key, spec.timeout_s)
    return _PLANNERS[key]


def run_task(task: RolloutTask, spec: RunSpec, out: Path) -> dict[str, Any]:
    """One rollout, scored, its result written; never raises for the rollout's own failure."""
    from artemis.sim.metrics import score_rollout

    scenario = task.scenario
    loop = replace(spec.loop, traffic=task.traffic)
    row: dict[str, Any] = {
        "scenario_id": scenario.scenario_id,
        "traffic": task.traffic,
        "planner": spec.planner.text,
        "layout": scenario.layout,
        "manoeuvre": scenario.manoeuvre,
    }
    try:
        planner = _planner(spec, Path(scenario.data_root), scenario.split)
        history = run_rollout(scenario, planner, loop, spec.planner.text)
        score = score_rollout(history)
        if spec.save_histories:
            history.save(result_path(out, task).with_suffix(".npz"))
        row |= {
            "status": "ok",
            "score": score.score,
            "metrics": score.to_dict()["metrics"],
            "report": score.to_dict()["report"],
            "plan_latency_s": [p.latency_s for p in history.plans],
            "planner_call_wall_s": history.meta["planner_call_wall_s"],
            "meta": history.meta,
        }
    except Exception as exc:  # a failed rollout is a result, never a crash of the run
        row |= {
            "status": "failed",
            "reason": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=6),
        }
    _write_json(result_path(out, task), row)
    return row


def read_results(out: Path) -> list[dict[str, Any]]:
    folder = Path(out) / ROLLOUTS
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]


_RUN: dict[str, Any] = {}


def _init_worker(spec: RunSpec, out: Path) -> None:
    _RUN.update(spec=spec, out=out)


def _run_in_worker(task: RolloutTask) -> dict[str, Any]:
    return run_task(task, _RUN["spec"], _RUN["out"])


def execute(
    tasks: Sequence[RolloutTask],
    spec: RunSpec,
    out: Path,
    workers: int = 1,
    engine: str = "auto",
    ray_address: str | None = None,
    progress: Callable[[dict], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``tasks``; ``engine`` auto: this process for one worker, else Ray if installed,
    else a process pool."""
    if engine == "auto" and workers > 1 and ray_available():
        engine = "ray"  # artemis sim's default for several workers, where Ray is installed
    rows = run_tasks(
        _run_in_worker,
        list(tasks),
        workers,
        engine,
        ray_address,
        _init_worker,
        (spec, Path(out)),
        ordered=False,
    )
    done = []
    for row in rows:
        done.append(row)
        if progress is not None:
            progress(row)
    return done
