"""What ``options.perception`` adds to ``POST /plan``: latency, answer size, encoding cost.

A real ``artemis serve`` with the shipped demo bundle (one intra-op thread) plans the example
scene; requests with and without the option alternate, so drift of the shared machine hits
both alike. Reported: client-side latency (p50/p95), the server's ``timing_ms.total``, the
answer's bytes, and the in-process cost of encoding one sample's perception (PNG + boxes).
JSON to ``bench/results/perception.json``.

    .venv/bin/python bench/bench_perception.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from http_server import ROOT, latency_summary, running
from results_io import emit, machine

from artemis.service.perception import perception_out
from artemis.service.runtime import PlannerRuntime
from artemis_client import request_from_folder

BUNDLE = ROOT / "bundles" / "artemis-demo"
SCENE = ROOT / "examples" / "scene"


def encode_cost_ms(repeats: int) -> float:
    """Median time of ``perception_out`` for one sample of a real plan of the bundle."""
    runtime = PlannerRuntime(BUNDLE, intra_op_threads=1)
    shapes = [runtime.camera_shape, runtime.lidar_shape]
    rng = np.random.default_rng(0)
    camera, lidar = (rng.random((1, *s), dtype=np.float32) for s in shapes)
    status = np.zeros((1, 8), dtype=np.float32)
    status[0, 1] = 1.0
    result = runtime.plan(camera, lidar, status)
    target = runtime.feature_config.target
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        perception_out(result.perception, 0, target)
        times.append((time.perf_counter() - start) * 1000.0)
    return round(float(np.median(times)), 3)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=60, help="per variant")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/perception.json")
    args = parser.parse_args(argv)
    bodies = {
        name: request_from_folder(SCENE).options(perception=flag).build().model_dump(mode="json")
        for name, flag in (("without", False), ("with", True))
    }
    machine_start = machine()
    client: dict[str, list[float]] = {name: [] for name in bodies}
    server: dict[str, list[float]] = {name: [] for name in bodies}
    size: dict[str, int] = {}
    command = [sys.executable, "-m", "artemis.cli", "serve", "--bundle", str(BUNDLE)]
    env = {"ARTEMIS_THREADS": "1", "OMP_NUM_THREADS": "1", "ARTEMIS_LOG_LEVEL": "warning"}
    with (
        running([*command, "--port", "{port}"], env) as srv,
        httpx.Client(base_url=srv["url"], timeout=60) as session,
    ):
        for _ in range(3):
            for body in bodies.values():
                session.post("/plan", json=body).raise_for_status()
        for _ in range(args.requests):
            for name, body in bodies.items():
                start = time.perf_counter()
                response = session.post("/plan", json=body)
                client[name].append((time.perf_counter() - start) * 1000.0)
                response.raise_for_status()
                server[name].append(response.json()["timing_ms"]["total"])
                size[name] = len(response.content)
    summary = {
        name: {
            "client_ms": latency_summary(client[name]),
            "server_total_ms": latency_summary(server[name]),
            "answer_bytes": size[name],
        }
        for name in bodies
    }
    with_, without = summary["with"], summary["without"]
    report = {
        "benchmark": "POST /plan with and without options.perception (alternating requests)",
        "bundle": "bundles/artemis-demo (BEV map 32x64 at 1 m, 30 agent queries), 1 thread",
        "body": "examples/scene, no proposals",
        "machine": machine_start,
        **summary,
        "added": {
            "client_p50_ms": round(with_["client_ms"]["p50"] - without["client_ms"]["p50"], 2),
            "client_p50_ratio": round(with_["client_ms"]["p50"] / without["client_ms"]["p50"], 3),
            "answer_bytes": with_["answer_bytes"] - without["answer_bytes"],
            "encode_one_sample_ms": encode_cost_ms(200),
        },
    }
    emit(report, args.out, headline="added")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
