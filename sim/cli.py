"""``artemis sim``: closed-loop simulation of a planner in the synthetic world.

  artemis sim scenarios --data D --split S [--scenarios N --seed K] [--json]
      list the closed-loop scenarios (or a stratified draw of N), with layout and manoeuvre
  artemis sim run --data D --split S --planner SPEC --out DIR [--scenarios N] ...
      drive SPEC through them, with reactive and non-reactive traffic, and score CLS-R / CLS-NR
  artemis sim picture --run DIR --scenario ID --traffic T --out FILE.gif | FILE.png --filmstrip
      draw one rollout of a run: an animated bird's-eye view (GIF), or a filmstrip (PNG)
  artemis sim recovery --data D --split TRAIN --out-split NAME [--samples-per-start K] ...
      perturbed starts on a training split, labelled by PDM-Closed driving back, as a NAVSIM split

Planner specs: expert, log-replay, constant-velocity, constant-turn-rate, pdm-closed,
ego-mlp[:SPLIT], bundle:DIR, checkpoint:FILE, url:http://HOST:PORT. A rerun into the same
--out resumes: finished rollouts are not redone.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from artemis.core.parallel import ENGINES
from artemis.sim.history import ScenarioRef
from artemis.sim.latency import Latency
from artemis.sim.loop import EGO_STATUS, TRAFFIC, LoopConfig
from artemis.sim.pictures import EVERY, PANELS, VIEW_M, draw_run_rollout
from artemis.sim.planners import PlannerSpec, PlannerSpecError, parse_planner_spec
from artemis.sim.report import summarise, summary_table
from artemis.sim.runner import RunFolderError, RunSpec, execute, prepare_run, read_results
from artemis.sim.tracking import PLAN_HEADINGS
from artemis.world.scenarios import ClosedLoopScenario, list_closed_loop, stratified_draw

SUMMARY_JSON = "summary.json"


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, help="data root of generated splits")
    p.add_argument("--split", required=True, help="a split generated into --data")
    p.add_argument(
        "--scenarios",
        type=int,
        default=None,
        help="a stratified draw of this many (layout x manoeuvre, fixed mix); default: all",
    )
    p.add_argument("--seed", type=int, default=0, help="the draw's seed")
    p.add_argument("--stride", type=int, default=10, help="frames between starts of one log")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis sim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    listing = sub.add_parser("scenarios", help="list the closed-loop scenarios")
    _scenario_args(listing)
    listing.add_argument("--json", action="store_true", help="print JSON")
    run = sub.add_parser("run", help="simulate a planner and score it")
    _scenario_args(run)
    run.add_argument("--planner", required=True, help="planner spec (see artemis sim --help)")
    run.add_argument("--out", type=Path, required=True, help="run folder (resumable)")
    run.add_argument(
        "--traffic", choices=(*TRAFFIC, "both"), default="both", help="kind of traffic"
    )
    run.add_argument("--replan-hz", type=float, default=10.0, help="planner calls per second")
    run.add_argument(
        "--latency", default="0", help="milliseconds from a plan's request to its use, or measured"
    )
    run.add_argument("--horizon-s", type=float, default=15.0, help="simulated seconds")
    run.add_argument(
        "--ego-status",
        choices=EGO_STATUS,
        default="live",
        help="the planner's ego status: live, zero, frozen at the start, or without its "
        "acceleration (probes)",
    )
    run.add_argument(
        "--plan-headings",
        choices=PLAN_HEADINGS,
        default="planned",
        help="the tracker follows the plan's headings, or each the direction along its path",
    )
    run.add_argument("--workers", type=int, default=1, help="rollouts at once")
    run.add_argument("--engine", choices=ENGINES, default="auto", help="how workers run")
    run.add_argument("--ray-address", default=None, help="join this Ray cluster")
    run.add_argument("--api-key", default=None, help="url planners: the service's API key")
    run.add_argument("--timeout-s", type=float, default=30.0, help="url planners: per call")
    run.add_argument("--no-histories", action="store_true", help="keep the scores only")
    run.add_argument("--no-progress", action="store_true")
    _recovery_args(sub)
    picture = sub.add_parser("picture", help="draw one rollout of a run (GIF or filmstrip PNG)")
    picture.add_argument("--run", type=Path, required=True, help="a run folder of artemis sim run")
    picture.add_argument("--scenario", required=True, help="scenario id (LOG@FRAME)")
    picture.add_argument("--traffic", choices=TRAFFIC, default="reactive", help="which rollout")
    picture.add_argument(
        "--out", type=Path, required=True, help="FILE.gif, or FILE.png with --filmstrip"
    )
    picture.add_argument("--filmstrip", action="store_true", help="panels side by side (PNG)")
    picture.add_argument(
        "--panels", type=int, default=PANELS, help="filmstrip: evenly spaced panels"
    )
    picture.add_argument(
        "--times", default=None, help="filmstrip: the panels' times instead (s, comma-separated)"
    )
    picture.add_argument(
        "--every", type=int, default=EVERY, help="animation: every N-th 10 Hz tick"
    )
    picture.add_argument("--view-m", type=float, default=VIEW_M, help="width of the view (m)")
    return p


def _recovery_args(sub: Any) -> None:
    rec = sub.add_parser(
        "recovery", help="perturbed starts labelled by PDM-Closed, written as a NAVSIM split"
    )
    rec.add_argument("--data", type=Path, required=True, help="data root of generated splits")
    rec.add_argument("--split", required=True, help="the training split to perturb (never test)")
    rec.add_argument("--out-split", required=True, help="the recovery split written into --data")
    rec.add_argument("--seed", type=int, default=0, help="seed of the perturbations")
    rec.add_argument("--samples-per-start", type=int, default=1, help="draws per start")
    rec.add_argument("--stride", type=int, default=4, help="frames between starts of one log")
    rec.add_argument("--future-frames", type=int, default=10, help="label length (0.5 s frames)")
    rec.add_argument(
        "--cameras", default="CAM_L0,CAM_F0,CAM_R0", help="cameras rendered (comma-separated)"
    )
    rec.add_argument("--lateral-m", type=float, nargs=2, default=(0.25, 2.0), metavar=("LO", "HI"))
    rec.add_argument(
        "--heading-deg", type=float, nargs=2, default=(5.0, 30.0), metavar=("LO", "HI")
    )
    rec.add_argument("--speed-fraction", type=float, default=0.3, help="speed within ± this")
    rec.add_argument("--p-heading", type=float, default=0.5, help="share of turned starts")
    rec.add_argument("--p-speed", type=float, default=0.5, help="share of re-speeded starts")
    rec.add_argument(
        "--teacher",
        choices=("pdm-closed-rejoin", "pdm-closed"),
        default="pdm-closed-rejoin",
        help="who labels: PDM-Closed shaped into a smooth rejoin (default), or as it is",
    )
    rec.add_argument("--rejoin-s", type=float, default=3.0, help="the rejoin's fade time (s)")
    rec.add_argument("--limit", type=int, default=None, help="at most this many samples")
    rec.add_argument("--workers", type=int, default=1, help="samples at once")
    rec.add_argument("--engine", choices=ENGINES, default="auto", help="how workers run")


def _recovery(args: argparse.Namespace) -> int:
    from artemis.sim.recovery import PerturbationConfig, RecoveryConfig, generate_recovery

    config = RecoveryConfig(
        data_root=str(Path(args.data).resolve()),
        source_split=args.split,
        out_split=args.out_split,
        seed=args.seed,
        samples_per_start=args.samples_per_start,
        stride=args.stride,
        future_frames=args.future_frames,
        cameras=tuple(c for c in args.cameras.split(",") if c),
        teacher=args.teacher,
        rejoin_s=args.rejoin_s,
        perturbation=PerturbationConfig(
            lateral_m=tuple(args.lateral_m),
            heading_deg=tuple(args.heading_deg),
            speed_fraction=args.speed_fraction,
            p_heading=args.p_heading,
            p_speed=args.p_speed,
        ),
    )
    summary = generate_recovery(config, args.workers, args.engine, args.limit)
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=1))
    return 0


def select_scenarios(args: argparse.Namespace) -> list[ClosedLoopScenario]:
    catalogue = list_closed_loop(args.data, args.split, args.stride)
    if not catalogue:
        raise ValueError(
            f"{args.data}: split {args.split!r} has no labelled logs (scenarios/{args.split}/); "
            "closed loop needs a split written by `artemis world generate`"
        )
    if args.scenarios is None:
        return catalogue
    if args.scenarios > len(catalogue):
        print(
            f"artemis sim: asked for {args.scenarios} scenarios, split {args.split!r} has "
            f"{len(catalogue)} (at --stride {args.stride}): all {len(catalogue)} are used; "
            "generate more logs or lower --stride for more",
            file=sys.stderr,
        )
    return stratified_draw(catalogue, args.scenarios, args.seed)


def _refs(args: argparse.Namespace, chosen: list[ClosedLoopScenario]) -> list[ScenarioRef]:
    return [
        ScenarioRef(
            str(Path(args.data).resolve()),
            args.split,
            s.log_name,
            s.start_frame,
            s.map_location,
            s.layout,
            s.manoeuvre,
        )
        for s in chosen
    ]


def check_planner(spec: PlannerSpec, api_key: str | None, timeout_s: float) -> None:
    """Fail before anything runs: a bundle that does not load, a service that is not ready."""
    if spec.kind == "bundle":
        from artemis.core.manifest import load_bundle_manifest

        try:
            load_bundle_manifest(Path(spec.argument))
        except Exception as exc:
            raise PlannerSpecError(f"bundle:{spec.argument}: {exc}") from exc
    if spec.kind == "url":
        try:
            from artemis_client import ArtemisClient
        except ImportError as exc:
            raise PlannerSpecError(
                f"url:{spec.argument}: url planners drive through the SDK, which is not "
                "installed (pip install ./clients/python, or make install)"
            ) from exc
        try:
            with ArtemisClient(spec.argument, api_key=api_key, timeout_s=timeout_s) as client:
                client.ready(wait=min(timeout_s, 10.0))
        except Exception as exc:
            raise PlannerSpecError(f"url:{spec.argument}: {exc}") from exc


def _finite(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _list(args: argparse.Namespace) -> int:
    chosen = select_scenarios(args)
    if args.json:
        print(json.dumps([asdict(s) | {"scenario_id": s.scenario_id} for s in chosen], indent=1))
        return 0
    print(f"{'scenario':<48} {'layout':<12} {'manoeuvre':<12} events")
    for s in chosen:
        print(f"{s.scenario_id:<48} {s.layout:<12} {s.manoeuvre:<12} {','.join(s.events)}")
    print(f"{len(chosen)} scenarios")
    return 0


def _run(args: argparse.Namespace) -> int:
    spec = parse_planner_spec(args.planner)
    latency = Latency.parse(args.latency)
    loop = LoopConfig(
        horizon_s=args.horizon_s,
        replan_hz=args.replan_hz,
        latency=latency,
        ego_status=args.ego_status,
        plan_headings=args.plan_headings,
    )
    traffic = list(TRAFFIC) if args.traffic == "both" else [args.traffic]
    if spec.kind == "expert" and args.traffic == "both":
        traffic = list(TRAFFIC)  # the same rollout twice: the log's agents are the live ones
    check_planner(spec, args.api_key, args.timeout_s)
    scenarios = _refs(args, select_scenarios(args))
    run = RunSpec(spec, loop, args.api_key, args.timeout_s, not args.no_histories)
    todo = prepare_run(args.out, run, scenarios, traffic)
    total = len(scenarios) * len(traffic)
    print(f"{spec.text}: {total} rollouts, {total - len(todo)} already done, {len(todo)} to run")

    def progress(row: dict) -> None:
        if args.no_progress:
            return
        what = f"{row['score']:.3f}" if row["status"] == "ok" else f"FAILED {row['reason']}"
        print(f"  {row['scenario_id']} {row['traffic']}: {what}", flush=True)

    execute(todo, run, args.out, args.workers, args.engine, args.ray_address, progress)
    summary = summarise(read_results(args.out)) | {"planner": spec.text, "split": args.split}
    (args.out / SUMMARY_JSON).write_text(json.dumps(_finite(summary), indent=1))
    print(summary_table(summary, f"{spec.text} on {args.split}"))
    print(f"results: {args.out}")
    return 0 if not summary["failed"] else 1


def _picture(args: argparse.Namespace) -> int:
    try:
        times = [float(t) for t in args.times.split(",")] if args.times else None
    except ValueError:
        raise ValueError(f"--times {args.times!r}: seconds, comma-separated") from None
    out = draw_run_rollout(
        args.run,
        args.scenario,
        args.traffic,
        args.out,
        filmstrip=args.filmstrip,
        every=args.every,
        panels=args.panels,
        times=times,
        view_m=args.view_m,
    )
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "picture":
            return _picture(args)
        if args.command == "recovery":
            return _recovery(args)
        return _list(args) if args.command == "scenarios" else _run(args)
    except (PlannerSpecError, RunFolderError, ValueError) as exc:
        print(f"artemis sim: {exc}", file=sys.stderr)
        return 2
