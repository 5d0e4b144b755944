"""Does uvicorn's ``[standard]`` extra pay for this service? uvloop + httptools against the
plain asyncio loop + h11, on the same app, bundle and request.

Each stack serves the shipped demo bundle (one intra-op thread) from a fresh process; measured
are the start-up to ready, sequential ``POST /plan`` latency on the example scene (with
proposals, as the CLI's plot asks), and ``GET /healthz`` latency and throughput (1 and 4
clients), where the HTTP stack is all the work. Stacks alternate over ``--rounds`` so drift of
the shared machine hits both. JSON to ``bench/results/serving_stack.json``.

    .venv/bin/python bench/bench_serving_stack.py   # needs uvloop and httptools installed
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path
from typing import Any

import httpx
from http_server import ROOT, latency_summary, run_clients, running
from results_io import emit, machine

from artemis_client import request_from_folder

STACKS = {"plain": ("asyncio", "h11"), "standard": ("uvloop", "httptools")}
LAUNCH = """
import sys, uvicorn
from artemis.service.app import create_app
from artemis.service.settings import settings_from_env
uvicorn.run(create_app(settings_from_env()), host="127.0.0.1", port=int(sys.argv[1]),
            loop=sys.argv[2], http=sys.argv[3], log_config=None, access_log=False)
"""


def timed(session: httpx.Client, method: str, path: str, **kwargs: Any) -> float:
    start = time.perf_counter()
    response = session.request(method, path, **kwargs)
    elapsed = (time.perf_counter() - start) * 1000.0
    response.raise_for_status()
    return elapsed


def health_throughput(url: str, clients: int, requests: int) -> float:
    def client() -> None:
        with httpx.Client(base_url=url, timeout=30) as session:
            for _ in range(requests):
                session.get("/healthz").raise_for_status()

    return clients * requests / run_clients(client, clients)


def measure(stack: str, body: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    loop, http = STACKS[stack]
    env = {"ARTEMIS_THREADS": "1", "OMP_NUM_THREADS": "1", "ARTEMIS_LOG_LEVEL": "warning"}
    command = [sys.executable, "-c", LAUNCH, "{port}", loop, http]
    with running(command, env) as server, httpx.Client(base_url=server["url"], timeout=60) as s:
        for _ in range(3):
            timed(s, "POST", "/plan", json=body)
        plan = [timed(s, "POST", "/plan", json=body) for _ in range(args.plans)]
        health = [timed(s, "GET", "/healthz") for _ in range(args.health)]
        rps = health_throughput(server["url"], 4, args.health // 4)
    return {"ready_s": server["ready_s"], "plan": plan, "health": health, "health_rps_4": rps}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--plans", type=int, default=30, help="/plan requests per round")
    parser.add_argument("--health", type=int, default=400, help="/healthz requests per round")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/serving_stack.json")
    args = parser.parse_args(argv)
    missing = [m for m in ("uvloop", "httptools") if importlib.util.find_spec(m) is None]
    if missing:
        print(f"bench_serving_stack: install {missing} to compare", file=sys.stderr)
        return 2
    body = (
        request_from_folder(ROOT / "examples" / "scene")
        .options(proposals=True)
        .build()
        .model_dump(mode="json")
    )
    machine_start = machine()
    rounds: dict[str, list[dict[str, Any]]] = {name: [] for name in STACKS}
    for _ in range(args.rounds):
        for name in STACKS:
            rounds[name].append(measure(name, body, args))
    results = {}
    for name, runs in rounds.items():
        results[name] = {
            "loop_http": list(STACKS[name]),
            "ready_s": [r["ready_s"] for r in runs],
            "plan_ms": latency_summary([v for r in runs for v in r["plan"]]),
            "healthz_ms": latency_summary([v for r in runs for v in r["health"]]),
            "healthz_rps_4_clients": round(sum(r["health_rps_4"] for r in runs) / len(runs), 1),
        }
    plain, standard = results["plain"], results["standard"]
    report = {
        "benchmark": "uvicorn stacks on the same app: asyncio + h11 vs uvloop + httptools",
        "bundle": "bundles/artemis-demo, 1 intra-op thread; body: examples/scene, proposals",
        "machine": machine_start,
        **results,
        "standard_over_plain": {
            "plan_p50_latency": round(standard["plan_ms"]["p50"] / plain["plan_ms"]["p50"], 3),
            "healthz_p50_latency": round(
                standard["healthz_ms"]["p50"] / plain["healthz_ms"]["p50"], 3
            ),
            "healthz_throughput": round(
                standard["healthz_rps_4_clients"] / plain["healthz_rps_4_clients"], 3
            ),
        },
    }
    emit(report, args.out, headline="standard_over_plain")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
