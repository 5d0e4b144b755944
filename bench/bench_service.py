"""Service benchmark: micro-batching off vs on, over HTTP against real ``artemis serve`` processes.

Modes: batching off with one worker (the default before measuring), batching off with as
many workers as the batch size (concurrency without batching: isolates what batching adds
beyond parallel decoding), and batching on. For each mode a server is started on 127.0.0.1 with the same bundle and threads; then
``--clients`` closed-loop clients each send ``--requests`` /plan requests of one synthetic
scene (plus a sequential single-client pass). Reports p50/p95/max latency and throughput per
mode and the on/off ratios, as JSON (default ``bench/results/service.json``).

    .venv/bin/python bench/bench_service.py --bundle bundles/artemis-demo
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from http_server import run_clients, running
from PIL import Image
from results_io import emit, machine

from artemis.core.config import CAMERA_NAMES

ROOT = Path(__file__).resolve().parents[1]


def scene_body(seed: int = 0, points: int = 4000) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    cameras = {}
    for name in CAMERA_NAMES:
        buffer = io.BytesIO()
        Image.fromarray(rng.integers(0, 255, (270, 480, 3), dtype=np.uint8)).save(buffer, "JPEG")
        cameras[name] = base64.b64encode(buffer.getvalue()).decode()
    cloud = np.concatenate(
        [rng.uniform(-40, 40, (points, 2)), rng.uniform(-1, 3, (points, 1))], axis=1
    ).astype("<f4")
    return {
        "ego": {"velocity": [5.0, 0.0], "acceleration": [0.0, 0.0], "driving_command": "straight"},
        "cameras": cameras,
        "lidar": {"points": base64.b64encode(cloud.tobytes()).decode(), "num_fields": 3},
        "options": {"proposals": True},
    }


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q)) if values else float("nan")


def run_load(url: str, body: dict[str, Any], clients: int, requests: int) -> dict[str, Any]:
    latencies: list[float] = []
    statuses: dict[str, int] = {}
    lock = threading.Lock()

    def client() -> None:
        with httpx.Client(timeout=120) as session:
            for _ in range(requests):
                start = time.perf_counter()
                response = session.post(url + "/plan", json=body)
                elapsed = (time.perf_counter() - start) * 1000
                with lock:
                    statuses[str(response.status_code)] = (
                        statuses.get(str(response.status_code), 0) + 1
                    )
                    if response.status_code == 200:
                        latencies.append(elapsed)

    wall = run_clients(client, clients)
    return {
        "clients": clients,
        "requests": clients * requests,
        "statuses": statuses,
        "wall_s": round(wall, 3),
        "throughput_rps": round(len(latencies) / wall, 3),
        "latency_ms": {
            "p50": round(percentile(latencies, 50), 2),
            "p95": round(percentile(latencies, 95), 2),
            "max": round(max(latencies, default=float("nan")), 2),
        },
    }


def bench_mode(
    bundle: Path, env: dict[str, str], body: dict[str, Any], args: argparse.Namespace
) -> dict[str, Any]:
    command = [sys.executable, "-m", "artemis.cli", "serve", "--bundle", str(bundle)]
    with running([*command, "--port", "{port}"], env) as server:
        url = server["url"]
        run_load(url, body, 1, 2)  # warm caches and connections
        return {
            "settings": env,
            "sequential": run_load(url, body, 1, args.requests),
            "concurrent": run_load(url, body, args.clients, args.requests),
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=ROOT / "bundles" / "artemis-demo")
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--requests", type=int, default=10, help="per client")
    parser.add_argument("--batch-max", type=int, default=4)
    parser.add_argument("--batch-wait-ms", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=None, help="ARTEMIS_THREADS (default: auto)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "service.json")
    args = parser.parse_args(argv)
    if not (args.bundle / "manifest.json").is_file():
        print(f"bench_service: no bundle at {args.bundle}", file=sys.stderr)
        return 2
    common = {"ARTEMIS_QUEUE_SIZE": str(4 * args.clients), "ARTEMIS_LOG_LEVEL": "warning"}
    if args.threads:
        common["ARTEMIS_THREADS"] = str(args.threads)
    body = scene_body()
    machine_start = machine()
    modes = {
        "batching_off": {"ARTEMIS_BATCH_MAX": "1", "ARTEMIS_WORKERS": "1"},
        "batching_off_workers": {"ARTEMIS_BATCH_MAX": "1", "ARTEMIS_WORKERS": str(args.batch_max)},
        "batching_on": {
            "ARTEMIS_BATCH_MAX": str(args.batch_max),
            "ARTEMIS_BATCH_WAIT_MS": str(args.batch_wait_ms),
        },
    }
    runs = {
        name: bench_mode(args.bundle, {**common, **env}, body, args) for name, env in modes.items()
    }
    on = runs["batching_on"]

    def ratios(base: dict[str, Any]) -> dict[str, float]:
        return {
            "concurrent_throughput": round(
                on["concurrent"]["throughput_rps"] / base["concurrent"]["throughput_rps"], 3
            ),
            "concurrent_p50_latency": round(
                on["concurrent"]["latency_ms"]["p50"] / base["concurrent"]["latency_ms"]["p50"], 3
            ),
            "sequential_p50_latency": round(
                on["sequential"]["latency_ms"]["p50"] / base["sequential"]["latency_ms"]["p50"], 3
            ),
        }

    result = {
        "benchmark": "service micro-batching (POST /plan with proposals, one synthetic scene)",
        "bundle": json.loads((args.bundle / "manifest.json").read_text())["name"],
        "machine": machine_start,
        **runs,
        "ratios_on_over_off": ratios(runs["batching_off"]),
        "ratios_on_over_off_workers": ratios(runs["batching_off_workers"]),
    }
    emit(result, args.out, headline=("ratios_on_over_off", "ratios_on_over_off_workers"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
