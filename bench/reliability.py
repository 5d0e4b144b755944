"""Reliability runs of issue 13 against real ``artemis serve`` processes on 127.0.0.1.

    .venv/bin/python bench/reliability.py fuzz      # ≥ 5,000 schemathesis cases, --checks all
    .venv/bin/python bench/reliability.py soak      # 4 clients for 10 minutes
    .venv/bin/python bench/reliability.py overload  # 4× the sustainable rate for 60 s

Each serves the shipped demo bundle (``--bundle``) with default settings and writes
``bench/results/reliability_<run>.json`` with the machine (``results_io``: CPU, cores, the load
average before and after; other work sharing the machine shows in the figures). The
harnesses are the CI tests' (tests/reliability: fuzz.py, load.py); the scene is a synthetic
NAVSIM keyframe (tests/service_bundle.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for folder in ("tests", "tests/e2e", "tests/reliability"):
    sys.path.insert(0, str(ROOT / folder))

from fuzz import FuzzPass, run_fuzz  # noqa: E402
from load import overload, server_side, service_time, soak, soak_mix  # noqa: E402
from results_io import emit, machine  # noqa: E402
from service_bundle import plan_body, scene_files  # noqa: E402
from service_server import serve_until_done  # noqa: E402

RESULTS = ROOT / "bench" / "results"


def run_fuzz_bench(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    log = work / "server.log"
    passes = [
        FuzzPass(args.max_examples),
        FuzzPass(args.positive_examples, mode="positive", phases="fuzzing"),
    ]
    for server in serve_until_done(args.bundle, log, ARTEMIS_MAX_SAMPLES=str(args.max_samples)):
        result = run_fuzz(server.url, passes, work / "report", seed=args.seed, timeout_s=3600)
        result["server_alive_after"] = server.get("/healthz").status_code == 200
    result.pop("output_tail")
    result["goal"] = ">= 5,000 cases, 0 5xx, 0 schema violations, a real share of 200s"
    result["met"] = (
        result["cases"] >= 5000
        and result["server_errors"] == 0
        and result["schema_violations"] == 0
        and not result["failed_checks"]
    )
    return {"seed": args.seed, "max_samples": args.max_samples, **result}


def run_soak_bench(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    scene = scene_files(work / "scene")
    for server in serve_until_done(args.bundle, work / "server.log"):
        result = soak(
            server.url,
            server.process.pid,
            soak_mix(plan_body(scene)),
            args.clients,
            args.duration_s,
            args.warmup_s,
            sample_every_s=5.0,
        )
    result["goal"] = "0 errors, RSS growth <= 10 % after warm-up, flat fds and threads"
    result["met"] = (
        result["errors"] == 0
        and result["rss_growth"] <= 0.10
        and len(set(result["fds_after_warmup"])) == 1
        and len(set(result["threads_after_warmup"])) == 1
    )
    return result


def run_overload_bench(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    scene = scene_files(work / "scene")
    body = json.dumps(plan_body(scene, proposals=True)).encode()
    log = work / "server.log"
    for server in serve_until_done(args.bundle, log):
        seconds = service_time(server.url, body, runs=10)
        result = overload(server.url, body, 1.0 / seconds, args.multiple, args.duration_s)
    result["service_time_ms"] = round(seconds * 1000, 1)
    result["server_side"] = {
        "refused_503": server_side(log, "/plan", 503),
        "served_200": server_side(log, "/plan", 200),
        "/experts": server_side(log, "/experts", 200),
    }
    result["goal"] = "503 p99 <= 50 ms with Retry-After on each; /healthz and /experts p99 <= 50 ms"
    result["met"] = (
        result["errors"] == 0
        and result["missing_retry_after"] == 0
        and result["refused_503"]["p99_ms"] <= 50
        and all(p["p99_ms"] <= 50 for p in result["probes"].values())
    )
    return result


RUNS = {"fuzz": run_fuzz_bench, "soak": run_soak_bench, "overload": run_overload_bench}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", choices=sorted(RUNS))
    parser.add_argument("--bundle", type=Path, default=ROOT / "bundles" / "artemis-demo")
    parser.add_argument("--out", type=Path, help="default bench/results/reliability_<run>.json")
    parser.add_argument(
        "--max-examples", type=int, default=2600, help="fuzz: the mode-all pass, per operation"
    )
    parser.add_argument(
        "--positive-examples", type=int, default=2500, help="fuzz: the positive-only pass"
    )
    parser.add_argument(
        "--max-samples", type=int, default=2, help="fuzz: the server's samples limit"
    )
    parser.add_argument("--seed", type=int, default=13, help="fuzz: schemathesis seed")
    parser.add_argument("--clients", type=int, default=4, help="soak: closed-loop clients")
    parser.add_argument("--duration-s", type=float, help="soak: 600, overload: 60")
    parser.add_argument("--warmup-s", type=float, default=120.0, help="soak: warm-up excluded")
    parser.add_argument("--multiple", type=float, default=4.0, help="overload: × sustainable rate")
    args = parser.parse_args()
    if args.duration_s is None:
        args.duration_s = 600.0 if args.run == "soak" else 60.0
    started = time.monotonic()
    machine_start = machine(nice=os.nice(0))
    with tempfile.TemporaryDirectory(prefix="artemis-reliability-") as tmp:
        result = RUNS[args.run](args, Path(tmp))
    document = {
        "run": args.run,
        "command": " ".join(["bench/reliability.py", *sys.argv[1:]]),
        "bundle": str(
            args.bundle.resolve().relative_to(ROOT)
            if args.bundle.resolve().is_relative_to(ROOT)
            else args.bundle
        ),
        "machine": {**machine_start, "wall_s": round(time.monotonic() - started, 1)},
        **result,
    }
    summary = tuple(k for k in document if k not in ("samples", "failures", "machine"))
    emit(document, args.out or RESULTS / f"reliability_{args.run}.json", summary, indent=1)


if __name__ == "__main__":
    main()
