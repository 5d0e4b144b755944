"""``artemis train dagger``: DAgger on the training worlds with a PDM-Closed teacher.

One resumable command (Ross et al., 2011, with the capped buffer that critical-state DAgger
needed in CARLA, where plain DAgger degraded by its third iteration)::

    artemis train dagger --data D --split train --base-splits train,rec --val-split cl-val \\
        --init CKPT --iterations 2 --out runs/dagger

Iteration i, each step recorded in ``OUT/dagger.json`` and skipped when a rerun finds it done:

1. **collect**: the student (the last iteration's checkpoint; ``--init`` first) drives
   ``--scenarios`` closed-loop starts of the *training* split (never a held-out one) in
   reactive traffic at 2 Hz, β-mixed (:class:`artemis.sim.teacher.MixedPlanner`: the teacher's
   plan is executed with probability β = ``--beta`` · ``--beta-decay``^i);
2. **label**: every ``--every``-th state the student visited becomes a sample of split
   ``dagger-i``: the sensors re-rendered there, the teacher's plan from there as the label,
   kept only if the teacher's own rollout from there stays on the road
   (:mod:`artemis.sim.recovery`, the same code as the recovery split);
3. **buffer**: the newest DAgger splits whose samples total at most ``--buffer-cap``;
4. **train**: ``artemis train --init-from`` the student on ``--base-splits`` plus the buffer,
   ``--steps`` end-to-end steps;
5. **select**: the new checkpoint's CLS-R on ``--val-scenarios`` starts of ``--val-split`` (a
   validation split: neither the study's held-out split nor a training one), its validation L1
   as the tiebreak. The best iteration (the initial checkpoint is iteration -1) is ``best``.

The figure ``OUT/dagger.png`` draws every iteration's validation CLS-R.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

STATE_JSON = "dagger.json"


@dataclass(frozen=True)
class _RolloutJob:
    scenario: Any
    checkpoint: str
    beta: float
    seed: int


_PLANNERS: dict[str, Any] = {}


def _student(checkpoint: str) -> Any:
    from artemis.sim.planners import PlannerSpec, build_planner

    if checkpoint not in _PLANNERS:
        _PLANNERS[checkpoint] = build_planner(PlannerSpec("checkpoint", checkpoint), Path(), "")
    return _PLANNERS[checkpoint]


def _drive(job: _RolloutJob) -> dict[str, Any]:
    """One β-mixed rollout: its score and the ego state at every planner call."""
    from artemis.sim.loop import LoopConfig, run_rollout
    from artemis.sim.metrics import score_rollout
    from artemis.sim.teacher import MixedPlanner, RejoinTeacher

    planner = MixedPlanner(_student(job.checkpoint), RejoinTeacher(), job.beta, job.seed)
    loop = LoopConfig(replan_hz=2.0, traffic="reactive")
    try:
        history = run_rollout(job.scenario, planner, loop, planner.name)
        score = score_rollout(history)
    except Exception as exc:  # one rollout's failure is reported, never the run's crash
        return {"scenario_id": job.scenario.scenario_id, "error": f"{type(exc).__name__}: {exc}"}
    ticks = np.searchsorted(history.times, [p.t_request - 1e-9 for p in history.plans])
    return {
        "scenario_id": job.scenario.scenario_id,
        "score": score.score,
        "off_road": score.report.time_off_drivable_area_s > 0,
        "calls": [(float(history.times[k]), history.ego[k].tolist()) for k in ticks],
    }


def _run(command: list[str]) -> None:
    print("+", " ".join(command), flush=True)
    code = subprocess.run(command, check=False).returncode
    if code != 0:
        raise SystemExit(f"artemis train dagger: {command[1:3]} exited {code}")


def _refs(data: Path, split: str, count: int, seed: int) -> list[Any]:
    from artemis.sim.history import ScenarioRef
    from artemis.world.scenarios import list_closed_loop, stratified_draw

    chosen = stratified_draw(list_closed_loop(data, split, 10), count, seed)
    return [
        ScenarioRef(
            str(data), split, s.log_name, s.start_frame, s.map_location, s.layout, s.manoeuvre
        )
        for s in chosen
    ]


def _load_state(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    path = out / STATE_JSON
    settings = {k: str(v) for k, v in vars(args).items() if k not in ("iterations", "workers")}
    if path.exists():
        state = json.loads(path.read_text())
        if state["settings"] != settings:
            changed = sorted(k for k in settings if state["settings"].get(k) != settings[k])
            raise SystemExit(f"{out} holds a DAgger run of other settings ({', '.join(changed)})")
        return state
    return {"settings": settings, "iterations": []}


def _save_state(out: Path, state: dict[str, Any]) -> None:
    tmp = out / f".{STATE_JSON}.tmp"
    tmp.write_text(json.dumps(state, indent=1) + "\n")
    tmp.replace(out / STATE_JSON)


def _validate(args: argparse.Namespace, checkpoint: str, out: Path) -> dict[str, Any]:
    """Closed-loop CLS-R of a checkpoint on the validation draw (``artemis sim run``)."""
    run = out / "val-sim"
    _run(
        [
            str(args.bin / "artemis"), "sim", "run", "--data", str(args.data),
            "--split", args.val_split, "--scenarios", str(args.val_scenarios), "--seed", "0",
            "--planner", f"checkpoint:{checkpoint}", "--replan-hz", "2", "--traffic", "reactive",
            "--workers", str(args.workers), "--out", str(run), "--no-progress", "--no-histories",
        ]
    )  # fmt: skip
    summary = json.loads((run / "summary.json").read_text())["traffic"]["reactive"]
    return {
        "cls_r": summary["score"],
        "off_road_share": summary["per_scenario"]["off_drivable_share"],
        "drift": summary.get("drift", {}),
    }


def _val_l1(train_run: Path) -> float | None:
    from artemis.model.training.metrics import METRICS_NAME, read_metrics

    if not (train_run / METRICS_NAME).exists():
        return None
    values = [r["l1"] for r in read_metrics(train_run) if r.get("kind") == "val" and "l1" in r]
    return float(values[-1]) if values else None


def _collect(
    args: argparse.Namespace, i: int, student: str, beta: float
) -> tuple[list[Any], dict[str, Any]]:
    from artemis.core.parallel import run_tasks
    from artemis.sim.recovery import RecoveryTask
    from artemis.sim.tracking import PLAN_INTERVAL_S

    refs = _refs(args.data, args.split, args.scenarios, 1000 + i)
    jobs = [_RolloutJob(r, student, beta, i) for r in refs]
    results = list(run_tasks(_drive, jobs, args.workers, "process", ordered=True))
    tasks = []
    for ref, result in zip(refs, results):
        for c, (t, state) in enumerate(result.get("calls", [])):
            if c % args.every:
                continue
            frame = ref.start_frame + round(t / PLAN_INTERVAL_S)  # a log frame every call
            tasks.append(
                RecoveryTask(replace(ref, start_frame=frame), i, tuple(state), tag=f"d{i}c{c:02d}f")
            )
    scores = [r["score"] for r in results if "score" in r]
    mean = f"{np.mean(scores):.3f}" if scores else "-"
    print(f"iteration {i}: {len(tasks)} visited states, mean CLS-R {mean}", flush=True)
    return tasks, {
        "rollouts": len(results),
        "failed": sum("error" in r for r in results),
        "cls_r_mixed_mean": float(np.mean(scores)) if scores else None,
        "off_road_share": float(np.mean([r["off_road"] for r in results if "score" in r]))
        if scores
        else None,
    }


def _buffer(rows: list[dict[str, Any]], cap: int) -> list[str]:
    """The newest DAgger splits whose kept samples total at most ``cap`` (the newest always)."""
    splits, total = [], 0
    for row in reversed(rows):
        kept = row["label"]["kept"]
        if kept == 0:
            continue  # an iteration that kept no label has no split to train on
        if splits and total + kept > cap:
            break
        splits.append(row["split"])
        total += kept
    return list(reversed(splits))


def _plot(out: Path, state: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [state["initial"], *state["iterations"]]
    xs = list(range(-1, len(rows) - 1))
    means = [r["val"]["cls_r"]["mean"] for r in rows]
    low = [r["val"]["cls_r"]["mean"] - r["val"]["cls_r"]["low"] for r in rows]
    high = [r["val"]["cls_r"]["high"] - r["val"]["cls_r"]["mean"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.errorbar(xs, means, yerr=[low, high], marker="o", capsize=3)
    ax.set_xlabel("DAgger iteration (-1: the initial checkpoint)")
    ax.set_ylabel("validation CLS-R")
    ax.set_xticks(xs)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "dagger.png", dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from artemis.sim.recovery import RecoveryConfig, generate_recovery

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    state = _load_state(out, args)
    if "initial" not in state:
        state["initial"] = {
            "checkpoint": str(args.init),
            "val": _validate(args, str(args.init), out / "initial"),
        }
        _save_state(out, state)
    for i in range(len(state["iterations"]), args.iterations):
        student = state["iterations"][-1]["checkpoint"] if state["iterations"] else str(args.init)
        beta = args.beta * args.beta_decay**i
        folder = out / f"iter-{i}"
        tasks, collected = _collect(args, i, student, beta)
        split = f"{args.split_prefix}-{i}"
        config = RecoveryConfig(
            data_root=str(args.data), source_split=args.split, out_split=split, seed=i
        )
        label = generate_recovery(config, args.workers, "process", args.states, tasks=tasks)
        row = {"iteration": i, "beta": beta, "collect": collected, "split": split}
        row["label"] = {k: v for k, v in label.items() if k != "config"}
        buffer = _buffer([*state["iterations"], row], args.buffer_cap)
        train_run = folder / "train"
        command = [
            str(args.bin / "artemis"), "train", "--data", str(args.data),
            "--split", ",".join([*args.base_splits.split(","), *buffer]), "--config", args.config,
            "--out", str(train_run), "--cache", str(args.cache), "--steps-perception", "0",
            "--steps-e2e", str(args.steps), "--batch-size", str(args.batch_size),
            "--init-from", student, "--seed", str(i), "--no-progress", "--checkpoint-every", "100",
            "--status-dropout", str(args.status_dropout),
        ]  # fmt: skip
        if args.train_val_split:
            command += ["--val-split", args.train_val_split, "--no-val-pdms", "--val-every", "500"]
        if (train_run / "checkpoints" / "last.pt").exists():
            command.append("--resume")
        _run(command)
        checkpoint = str(train_run / "checkpoints" / "end_to_end.pt")
        row |= {
            "buffer": buffer,
            "checkpoint": checkpoint,
            "val": _validate(args, checkpoint, folder),
            "val_l1": _val_l1(train_run),
        }
        state["iterations"].append(row)  # only a finished iteration: a rerun redoes the rest
        _save_state(out, state)
    rows = [state["initial"], *state["iterations"]]
    best = max(
        range(len(rows)),
        key=lambda k: (rows[k]["val"]["cls_r"]["mean"], -(rows[k].get("val_l1") or 0.0)),
    )
    state["best"] = {"iteration": best - 1, "checkpoint": rows[best]["checkpoint"]}
    _save_state(out, state)
    _plot(out, state)
    print(json.dumps(state["best"]))
    return state


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis train dagger", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="data root of generated splits")
    p.add_argument(
        "--split", required=True, help="training split the student drives (not held out)"
    )
    p.add_argument(
        "--base-splits", required=True, help="splits always trained on (comma-separated)"
    )
    p.add_argument(
        "--val-split", required=True, help="validation split for selection (closed loop)"
    )
    p.add_argument("--init", type=Path, required=True, help="the first student's checkpoint")
    p.add_argument("--out", type=Path, required=True, help="run folder (resumable)")
    p.add_argument("--config", default="demo", help="model config of artemis train")
    p.add_argument(
        "--cache", type=Path, default=None, help="feature cache root (default OUT/cache)"
    )
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--beta", type=float, default=0.5, help="β at iteration 0")
    p.add_argument("--beta-decay", type=float, default=0.5, help="β's factor per iteration")
    p.add_argument("--scenarios", type=int, default=60, help="training starts driven per iteration")
    p.add_argument("--every", type=int, default=2, help="label every N-th visited state")
    p.add_argument("--states", type=int, default=400, help="at most this many labels per iteration")
    p.add_argument("--buffer-cap", type=int, default=1500, help="DAgger samples trained on at most")
    p.add_argument("--steps", type=int, default=1000, help="end-to-end steps per iteration")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--status-dropout", type=float, default=0.0, help="see artemis train")
    p.add_argument("--train-val-split", default=None, help="open-loop validation split (val L1)")
    p.add_argument("--val-scenarios", type=int, default=40, help="validation starts (reactive)")
    p.add_argument("--split-prefix", default="dagger", help="DAgger splits are PREFIX-i")
    p.add_argument("--workers", type=int, default=2)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    args.data = args.data.resolve()
    args.cache = (args.cache or args.out / "cache").resolve()
    args.bin = Path(sys.executable).parent
    if not 0.0 <= args.beta <= 1.0 or not 0.0 <= args.beta_decay <= 1.0:
        print("artemis train dagger: --beta and --beta-decay must lie in [0, 1]", file=sys.stderr)
        return 2
    if args.split == args.val_split:
        print(
            "artemis train dagger: the validation split must not be the training split",
            file=sys.stderr,
        )
        return 2
    run(args)
    return 0
