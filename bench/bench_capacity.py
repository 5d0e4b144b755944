"""What one replica sustains: open-loop Poisson load on one ``artemis serve`` process at rising
request rates, p50 / p99 / max latency at each, and the highest rate whose p99 stays within
2× its p50 (the sizing figure of docs/deploy.md).

Open loop (arrivals at exponential intervals, whatever the answers do), as a fleet of
simulation workers or vehicles sends: closed-loop clients would slow down with the server and
hide its queue. The request is the example scene (three front cameras and its LiDAR), encoded
once as the SDK's binary body and sent by a pool of client threads on this same machine (their
CPU is part of what the cores carry: a client elsewhere would leave the replica more). JSON to ``bench/results/capacity_<bundle>.json``.

    .venv/bin/python bench/bench_capacity.py --bundle bundles/artemis-demo --rates 5 10 20 30
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from http_server import running
from results_io import emit, machine

from artemis_client import ArtemisClient, request_from_folder
from artemis_client.binary import binary_plan_body

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "scene"
P99_OVER_P50 = 2.0


def offered(url: str, rate: float, seconds: float, seed: int, senders: int) -> dict:
    """Poisson arrivals at ``rate`` req/s for ``seconds``, sent by ``senders`` threads with a
    kept-alive connection each; a request's latency runs from its arrival time, so time spent
    waiting for a free sender counts (no coordinated omission)."""
    body, headers = binary_plan_body(request_from_folder(SCENE).build())
    rng = np.random.default_rng(seed)
    starts = np.cumsum(rng.exponential(1.0 / rate, size=int(rate * seconds * 2) + 10))
    starts = starts[starts < seconds]
    arrivals: queue.Queue[float | None] = queue.Queue()
    latencies: list[float] = []
    statuses: list[int] = []
    lock = threading.Lock()
    t0 = time.perf_counter() + 0.2

    def sender() -> None:
        with httpx.Client(base_url=url, timeout=60.0) as client:
            while (start := arrivals.get()) is not None:
                delay = t0 + start - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                try:
                    status = client.post("/plan", content=body, headers=headers).status_code
                except httpx.HTTPError:
                    status = 0
                done = time.perf_counter() - (t0 + start)
                with lock:
                    statuses.append(status)
                    if status == 200:
                        latencies.append(done)

    threads = [threading.Thread(target=sender) for _ in range(senders)]
    for start in starts:
        arrivals.put(float(start))
    for _ in threads:
        arrivals.put(None)
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall = time.perf_counter() - t0
    ms = np.array(latencies) * 1e3
    return {
        "offered_rps": rate,
        "sent": len(starts),
        "answered_200": len(latencies),
        "statuses": {str(k): statuses.count(k) for k in sorted(set(statuses))},
        "achieved_rps": len(latencies) / wall,
        "p50_ms": float(np.percentile(ms, 50)) if len(ms) else None,
        "p99_ms": float(np.percentile(ms, 99)) if len(ms) else None,
        "max_ms": float(ms.max()) if len(ms) else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=ROOT / "bundles" / "artemis-demo")
    p.add_argument("--rates", type=float, nargs="+", default=[5, 10, 15, 20, 25, 30])
    p.add_argument("--seconds", type=float, default=10.0, help="per rate")
    p.add_argument("--warmup", type=int, default=10, help="requests before measuring")
    p.add_argument("--senders", type=int, default=8, help="client threads, one connection each")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    out = args.out or ROOT / "bench" / "results" / f"capacity_{args.bundle.name}.json"
    record = machine()
    command = [
        sys.executable,
        "-m",
        "artemis.cli",
        "serve",
        "--bundle",
        str(args.bundle),
        "--host",
        "127.0.0.1",
        "--port",
        "{port}",
    ]
    levels = []
    with running(command, {}) as server:
        with ArtemisClient(server["url"], timeout_s=60) as client:
            request = request_from_folder(SCENE).build()
            for _ in range(args.warmup):
                client.plan(request)
        for k, rate in enumerate(sorted(args.rates)):
            levels.append(offered(server["url"], rate, args.seconds, k, args.senders))
            print(levels[-1], flush=True)
    within = [
        lvl
        for lvl in levels
        if lvl["answered_200"] == lvl["sent"]
        and lvl["achieved_rps"] >= 0.9 * lvl["offered_rps"]  # keeping up, not saturated
        and lvl["p99_ms"] <= P99_OVER_P50 * lvl["p50_ms"]
    ]
    result = {
        "what": "one replica under open-loop Poisson load: latency by offered rate",
        "command": "python bench/bench_capacity.py --bundle "
        + str(args.bundle)
        + " --rates "
        + " ".join(f"{r:g}" for r in args.rates),
        "bundle": args.bundle.name,
        "machine": record,
        "levels": levels,
        "sustained_rps_p99_within_2x_p50": max(
            (lvl["offered_rps"] for lvl in within), default=None
        ),
    }
    emit(result, out, headline=("levels", "sustained_rps_p99_within_2x_p50"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
