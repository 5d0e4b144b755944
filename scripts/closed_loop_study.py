"""The closed-loop study (docs/closed-loop.md), regenerable with one command:

    .venv/bin/python scripts/closed_loop_study.py --work runs/closed-loop-study

Stages (``--stages``, all by default), each resumable (finished rollouts are not redone):
  data     a held-out split no training saw (seed 301; the demo bundle trained on 101-104)
  closed   every planner through the same stratified draw of scenarios, CLS-NR and CLS-R
  open     each planner's PDMS / EPDMS on the same start frames (``artemis eval --tokens``)
  latency  the demo bundle under reactive traffic at fixed latencies, with the paper-size
           bundle's measured ``POST /plan`` latency, and over HTTP with ``--latency measured``
  report   the tables as JSON (``--json``), open against closed loop (Spearman ρ and Kendall τ
           with bootstrap intervals over scenarios, the pairs whose order flips), by scenario

Planners are ``artemis sim`` specs; ``--planners`` replaces the default list.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPLIT, SEED = "cl-heldout", 301
DEMO = "bundles/artemis-demo"
PLANNERS = (
    "expert",
    "log-replay",
    "constant-velocity",
    "constant-turn-rate",
    "ego-mlp",
    "pdm-closed",
    f"bundle:{DEMO}",
)
# What each closed-loop planner is open-loop: the logged drivers are the human's trajectory.
OPEN_LOOP = {"expert": ["--planner", "human"], "log-replay": ["--planner", "human"]}
LATENCIES_MS = (0, 100, 200, 400, 800)
STAGES = ("data", "closed", "open", "latency", "report")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, required=True, help="study folder (resumable)")
    p.add_argument("--logs", type=int, default=40, help="logs of the held-out split")
    p.add_argument("--scenarios", type=int, default=100, help="stratified draw size")
    p.add_argument("--replan-hz", type=float, default=2.0, help="the study's planning rate")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--planners", nargs="+", default=list(PLANNERS))
    p.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    p.add_argument(
        "--paper-latency-ms",
        type=float,
        default=None,
        help="the paper-size bundle's measured POST /plan p50 on this machine (latency stage)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the report here")
    p.add_argument("--bin", type=Path, default=ROOT / ".venv" / "bin")
    return p.parse_args(argv)


def _name(spec: str) -> str:
    return spec.replace("bundle:", "bundle-").replace("/", "_").replace(":", "_")


def _run(args: argparse.Namespace, *command: str) -> None:
    """Run one stage's command; exit 1 (some rollouts or tokens failed, recorded in their
    results) lets the study go on, anything else stops it."""
    print("$", " ".join(command), flush=True)
    code = subprocess.run(command, check=False, cwd=ROOT).returncode
    if code not in (0, 1):
        raise SystemExit(f"closed_loop_study: {command[1:3]} exited {code}")


def data(args: argparse.Namespace) -> Path:
    root = args.work / "data"
    if not (root / "navsim_logs" / SPLIT).is_dir():
        _run(
            args,
            str(args.bin / "artemis"),
            "world",
            "generate",
            "--out",
            str(root),
            "--split",
            SPLIT,
            "--scenes",
            str(args.logs),
            "--seed",
            str(SEED),
            "--cameras",
            "CAM_F0,CAM_L0,CAM_R0",
            "--workers",
            str(args.workers),
        )
    return root


def _scenario_args(args: argparse.Namespace, root: Path) -> list[str]:
    return [
        "--data",
        str(root),
        "--split",
        SPLIT,
        "--scenarios",
        str(args.scenarios),
        "--seed",
        "0",
    ]


def _sim(args: argparse.Namespace, root: Path, planner: str, out: Path, *extra: str) -> None:
    _run(
        args,
        str(args.bin / "artemis"),
        "sim",
        "run",
        *_scenario_args(args, root),
        "--planner",
        planner,
        "--out",
        str(out),
        "--replan-hz",
        str(args.replan_hz),
        "--workers",
        str(args.workers),
        "--no-progress",
        *extra,
    )


def closed(args: argparse.Namespace, root: Path) -> None:
    for planner in args.planners:
        _sim(args, root, planner, args.work / "closed" / _name(planner))


def _tokens(args: argparse.Namespace, root: Path) -> Path:
    path = args.work / "start_tokens.txt"
    listed = subprocess.run(
        [str(args.bin / "artemis"), "sim", "scenarios", *_scenario_args(args, root), "--json"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    path.write_text("\n".join(s["token"] for s in json.loads(listed.stdout)) + "\n")
    return path


def open_loop(args: argparse.Namespace, root: Path) -> None:
    tokens = _tokens(args, root)
    for planner in args.planners:
        out = args.work / "open" / _name(planner)
        if (out / "results.json").exists():
            continue
        if planner in OPEN_LOOP:
            source = OPEN_LOOP[planner]
        elif planner.startswith("bundle:"):
            source = ["--bundle", planner.split(":", 1)[1]]
        elif planner.startswith("checkpoint:"):
            source = ["--checkpoint", planner.split(":", 1)[1]]
        else:
            source = ["--planner", planner.split(":")[0]]
        _run(
            args,
            str(args.bin / "artemis"),
            "eval",
            "--data",
            str(root),
            "--split",
            SPLIT,
            "--out",
            str(out),
            *source,
            "--tokens",
            str(tokens),
            "--workers",
            str(args.workers),
            "--no-progress",
        )


def latency(args: argparse.Namespace, root: Path) -> None:
    values = [*LATENCIES_MS]
    if args.paper_latency_ms is not None:
        values.append(args.paper_latency_ms)
    for ms in values:
        _sim(
            args,
            root,
            f"bundle:{DEMO}",
            args.work / "latency" / f"{ms:g}ms",
            "--traffic",
            "reactive",
            "--latency",
            f"{ms:g}",
        )
    with _served(args) as url:
        _sim(
            args,
            root,
            f"url:{url}",
            args.work / "latency" / "http-measured",
            "--traffic",
            "reactive",
            "--latency",
            "measured",
        )


@contextlib.contextmanager
def _served(args: argparse.Namespace):
    import socket
    import time
    import urllib.request

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen(
        [
            str(args.bin / "artemis"),
            "serve",
            "--bundle",
            DEMO,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        cwd=ROOT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            with contextlib.suppress(OSError):
                if urllib.request.urlopen(url + "/readyz", timeout=2).status == 200:
                    break
            time.sleep(0.1)
        yield url
    finally:
        server.terminate()
        server.wait(timeout=60)


def _rows(folder: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((folder / "rollouts").glob("*.json"))]


def _bootstrap(values: np.ndarray, statistic, resamples: int = 2000, seed: int = 0) -> dict:
    """Percentile interval of ``statistic`` over resampled scenarios (rows of ``values``)."""
    rng = np.random.default_rng(seed)
    n = len(values)
    draws = [statistic(values[rng.integers(0, n, n)]) for _ in range(resamples)]
    draws = [d for d in draws if np.isfinite(d)]
    point = statistic(values)
    if not draws:
        return {"value": point, "low": None, "high": None}
    low, high = np.percentile(draws, [2.5, 97.5])
    return {"value": float(point), "low": float(low), "high": float(high)}


def report(args: argparse.Namespace) -> dict[str, Any]:
    from scipy.stats import kendalltau, spearmanr

    from artemis.sim.report import bootstrap_mean

    out: dict[str, Any] = {
        "split": SPLIT,
        "seed": SEED,
        "replan_hz": args.replan_hz,
        "closed": {},
        "open": {},
        "latency": {},
    }
    listing = args.work / "start_tokens.txt"
    scenario_scores: dict[str, dict[str, dict[str, float]]] = {}
    for planner in args.planners:
        rows = _rows(args.work / "closed" / _name(planner))
        entry: dict[str, Any] = {}
        for traffic in ("non_reactive", "reactive"):
            ok = [r for r in rows if r["traffic"] == traffic and r["status"] == "ok"]
            entry[traffic] = bootstrap_mean([r["score"] for r in ok]) | {
                "failed": sum(r["traffic"] == traffic and r["status"] != "ok" for r in rows)
            }
            for r in ok:
                scenario_scores.setdefault(traffic, {}).setdefault(planner, {})[
                    r["scenario_id"]
                ] = r["score"]
            if traffic == "reactive":
                for key in ("layout", "manoeuvre"):
                    groups: dict[str, list[float]] = {}
                    for r in ok:
                        groups.setdefault(r[key], []).append(r["score"])
                    entry[f"reactive_by_{key}"] = {
                        k: bootstrap_mean(v) for k, v in sorted(groups.items())
                    }
        out["closed"][planner] = entry
        results = args.work / "open" / _name(planner) / "results.json"
        if results.exists():
            tokens = json.loads(results.read_text())["tokens"]
            valid = [t for t in tokens.values() if t.get("valid")]
            out["open"][planner] = {
                "pdms": float(np.mean([t["pdms"] for t in valid])) * 100 if valid else None,
                "epdms": float(np.mean([t["score"] for t in valid])) * 100 if valid else None,
                "tokens": len(valid),
            }
    out["open_vs_closed"] = _rank_agreement(out, scenario_scores, spearmanr, kendalltau)
    for folder in sorted((args.work / "latency").glob("*")):
        ok = [r for r in _rows(folder) if r["status"] == "ok"]
        latencies = [x for r in ok for x in r.get("planner_call_wall_s", [])]
        out["latency"][folder.name] = bootstrap_mean([r["score"] for r in ok]) | {
            "planner_call_ms_p50": float(np.median(latencies) * 1e3) if latencies else None
        }
    out["start_tokens"] = len(listing.read_text().split()) if listing.exists() else 0
    return out


def _rank_agreement(out: dict, scores: dict, spearmanr, kendalltau) -> dict[str, Any]:
    """Per traffic kind: ρ and τ between the planners' mean PDMS and mean CLS, each with a
    bootstrap interval over scenarios (the same resampled scenarios for both), and the pairs
    of planners whose order open loop and closed loop disagree on."""
    planners = [p for p in out["closed"] if out["open"].get(p, {}).get("pdms") is not None]
    result: dict[str, Any] = {}
    if len(planners) < 3:
        return result
    pdms = np.array([out["open"][p]["pdms"] for p in planners])
    for traffic, by_planner in scores.items():
        common = sorted(set.intersection(*(set(by_planner.get(p, {})) for p in planners)))
        if not common:
            continue
        table = np.array([[by_planner[p][s] for p in planners] for s in common])

        def rho(rows: np.ndarray) -> float:
            return float(spearmanr(pdms, rows.mean(axis=0)).statistic)

        def tau(rows: np.ndarray) -> float:
            return float(kendalltau(pdms, rows.mean(axis=0)).statistic)

        cls = table.mean(axis=0)
        flips = [
            [a, b]
            for (i, a), (j, b) in combinations(enumerate(planners), 2)
            if (pdms[i] - pdms[j]) * (cls[i] - cls[j]) < 0
        ]
        result[traffic] = {
            "planners": planners,
            "spearman_rho": _bootstrap(table, rho),
            "kendall_tau": _bootstrap(table, tau),
            "flipped_pairs": flips,
            "scenarios": len(common),
        }
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    root = data(args) if "data" in args.stages else args.work / "data"
    if "closed" in args.stages:
        closed(args, root)
    if "open" in args.stages:
        open_loop(args, root)
    if "latency" in args.stages:
        latency(args, root)
    if "report" in args.stages:
        result = report(args)
        text = json.dumps(result, indent=1, default=float)
        if args.json:
            args.json.write_text(text + "\n")
        print(text[:4000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
