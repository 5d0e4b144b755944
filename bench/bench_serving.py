"""Serving latency over HTTP with NAVSIM-sized payloads, several servers side by side.

The payload is what a NAVSIM client sends: the three front cameras of a synthetic scene
rendered at 1920×1080 (NAVSIM's native size) as JPEG quality 90 (``--image-size`` changes
it), and ``--points`` (default 100k) LiDAR points × 6 fields (the scene's sweep, tiled with
jitter). Each ``--server NAME,PYTHON,BUNDLE[,VAR=VALUE...]`` is a real ``artemis serve``
process started with that interpreter (so a baseline checkout's venv can serve its own
bundle) on 127.0.0.1; the pair ``BODY=binary`` (not passed to the server) makes its clients
send the binary body (a JSON header, then the raw JPEG files and points) instead of JSON with
base64. Either body is built per request from the raw JPEG bytes and float32 points, as a
client that has fresh sensor data each frame must, and that time counts in the latency.
For each server, one closed-loop client sends ``--requests``
sequential /plan requests with proposals off, then on; then ``--clients`` concurrent clients
(default 2 and 4) measure throughput with proposals off. Servers run one after another, and
the whole sweep repeats ``--passes`` times, interleaved, so they share the machine's load.
With ``--interleave`` every server of a pass is up at once (started one after another, so
that their warm-up measurements do not overlap) and the sequential requests take turns
between them, one request each, so that a drift of a noisy machine hits them alike; the
throughput runs stay one server at a time.

Reports client p50/p95, the server's own stage timings (median of ``timing_ms``), and the
throughput, with the load average before and after, as JSON.

    .venv/bin/python bench/bench_serving.py \\
        --server sparse,.venv/bin/python,runs/bench/paper --out bench/results/serving.json
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import io
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from http_server import run_clients, running
from PIL import Image
from results_io import emit, machine

from artemis.core.config import CAMERA_NAMES
from artemis_client.binary import binary_body

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("decode", "features", "perception", "bev_kv", "decoder", "refinement", "runtime")


BODIES = ("json", "binary")


@dataclass
class Server:
    name: str
    python: str
    bundle: str
    env: dict[str, str] = field(default_factory=dict)
    body: str = "json"

    @classmethod
    def parse(cls, text: str) -> Server:
        name, python, bundle, *pairs = text.split(",")
        env = dict(pair.split("=", 1) for pair in pairs)
        body = env.pop("BODY", "json")
        if body not in BODIES:
            raise argparse.ArgumentTypeError(f"BODY={body!r}: expected one of {BODIES}")
        return cls(name, python, bundle, env, body)


@dataclass(frozen=True)
class Payload:
    """One frame's raw sensor data: JPEG files by camera, float32 points [N, 6]."""

    ego: dict[str, Any]
    cameras: dict[str, bytes]
    points: np.ndarray

    def request(self, body: str, proposals: bool) -> dict[str, Any]:
        """httpx arguments of one ``POST /plan`` with a freshly encoded ``body``."""
        options = {"proposals": proposals}
        if body == "binary":
            points = self.points.astype("<f4").tobytes()
            fields = self.points.shape[1]
            content, headers = binary_body(self.ego, self.cameras, points, fields, options)
            return {"content": content, "headers": headers}
        cameras = {n: base64.b64encode(d).decode() for n, d in self.cameras.items()}
        points = base64.b64encode(self.points.astype("<f4").tobytes()).decode()
        lidar = {"points": points, "num_fields": self.points.shape[1]}
        return {"json": {"ego": self.ego, "cameras": cameras, "lidar": lidar, "options": options}}


def scene_payload(width: int, height: int, points: int, seed: int = 4) -> Payload:
    """Cameras and LiDAR of one synthetic frame at ``width``×``height`` (JPEG q90)."""
    from artemis.world.navsim.scene import SceneFilter, SceneLoader
    from artemis.world.synthetic.config import WorldConfig
    from artemis.world.synthetic.generate import generate_split

    with tempfile.TemporaryDirectory() as tmp:
        world = WorldConfig()
        world = replace(
            world,
            sensors=replace(world.sensors, image_width=width, image_height=height),
            frames_per_log=(16, 16),
        )
        list(generate_split(Path(tmp), "bench", 1, seed, world))
        loader = SceneLoader(Path(tmp), "bench", SceneFilter(num_future_frames=8))
        scene = loader.get_scene(loader.tokens[0])
        i = scene.current_index
        cameras = {}
        for name in CAMERA_NAMES:
            buffer = io.BytesIO()
            Image.fromarray(scene.camera_image(i, name)).save(buffer, "JPEG", quality=90)
            cameras[name] = buffer.getvalue()
        cloud = np.asarray(scene.lidar_points(i), dtype=np.float32).T
    rng = np.random.default_rng(seed)
    tiled = cloud[rng.integers(0, cloud.shape[0], points)]
    tiled[:, :3] += rng.normal(0.0, 0.05, (points, 3)).astype(np.float32)
    ego = {"velocity": [8.0, 0.0], "acceleration": [0.2, 0.0], "driving_command": "left"}
    return Payload(ego, cameras, tiled)


def serve_command(server: Server) -> list[str]:
    return [
        server.python,
        "-m",
        "artemis.cli",
        "serve",
        "--bundle",
        server.bundle,
        "--port",
        "{port}",
    ]


def sequential(
    url: str, payload: Payload, body: str, proposals: bool, requests: int
) -> dict[str, Any]:
    """``requests`` closed-loop /plan requests to one server (after one off the record)."""
    return alternating({url: url}, payload, {url: body}, proposals, requests)[url]


def alternating(
    urls: dict[str, str], payload: Payload, bodies: dict[str, str], proposals: bool, requests: int
) -> dict[str, dict[str, Any]]:
    """``requests`` closed-loop /plan requests to each server (after one off the record each),
    the servers taking turns one request each."""
    runs = {name: {"latencies_ms": [], "timing_ms": []} for name in urls}
    clients = {name: httpx.Client(timeout=300) for name in urls}
    try:
        for name, url in urls.items():  # the first request of each off the record
            request = payload.request(bodies[name], proposals)
            clients[name].post(url + "/plan", **request).raise_for_status()
        for _ in range(requests):
            for name, url in urls.items():
                start = time.perf_counter()
                response = clients[name].post(
                    url + "/plan", **payload.request(bodies[name], proposals)
                )
                runs[name]["latencies_ms"].append((time.perf_counter() - start) * 1e3)
                response.raise_for_status()
                runs[name]["timing_ms"].append(response.json()["timing_ms"])
    finally:
        for client in clients.values():
            client.close()
    return runs


def concurrent(
    url: str, payload: Payload, body: str, clients: int, requests: int
) -> dict[str, Any]:
    statuses: dict[str, int] = {}
    lock = threading.Lock()

    def client() -> None:
        with httpx.Client(timeout=300) as session:
            for _ in range(requests):
                response = session.post(url + "/plan", **payload.request(body, False))
                code = str(response.status_code)
                with lock:
                    statuses[code] = statuses.get(code, 0) + 1

    wall = run_clients(client, clients)
    return {
        "clients": clients,
        "statuses": statuses,
        "wall_s": wall,
        "throughput_rps": statuses.get("200", 0) / wall,
    }


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    latencies = [v for run in runs for v in run["latencies_ms"]]
    timings = [t for run in runs for t in run["timing_ms"]]
    return {
        "requests": len(latencies),
        "p50_ms": round(float(np.percentile(latencies, 50)), 1),
        "p95_ms": round(float(np.percentile(latencies, 95)), 1),
        "hz_at_p50": round(1000.0 / float(np.percentile(latencies, 50)), 2),
        "server_stage_median_ms": {
            s: round(statistics.median(t.get(s, 0.0) for t in timings), 1)
            for s in STAGES
            if any(s in t for t in timings)
        },
    }


def server_env(server: Server) -> dict[str, str]:
    return {"ARTEMIS_LOG_LEVEL": "warning", **server.env}


def interleaved_pass(
    args: argparse.Namespace, payload: Payload, raw: dict[str, dict[str, Any]]
) -> None:
    """One ``--interleave`` pass: every server up, sequential requests taking turns."""
    with contextlib.ExitStack() as stack:
        urls = {}
        for server in args.server:
            started = stack.enter_context(
                running(serve_command(server), server_env(server), timeout_s=300)
            )
            urls[server.name] = started["url"]
            raw[server.name]["ready_s"].append(started["ready_s"])
        bodies = {s.name: s.body for s in args.server}
        for name, url in urls.items():
            raw[name]["model"] = httpx.get(url + "/model", timeout=30).json().get("serving")
        for proposals, key in ((False, "off"), (True, "on")):
            for name, run in alternating(urls, payload, bodies, proposals, args.requests).items():
                raw[name][key].append(run)
        for name, url in urls.items():
            for clients in args.clients:
                raw[name]["concurrency"].append(
                    concurrent(url, payload, bodies[name], clients, args.concurrent_requests)
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", action="append", type=Server.parse, required=True)
    parser.add_argument("--image-size", default="1920x1080")
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--requests", type=int, default=15)
    parser.add_argument("--clients", type=int, nargs="*", default=[2, 4])
    parser.add_argument("--concurrent-requests", type=int, default=6)
    parser.add_argument("--passes", type=int, default=2)
    parser.add_argument("--interleave", action="store_true", help="requests take turns")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    width, height = (int(v) for v in args.image_size.split("x"))
    payload = scene_payload(width, height, args.points)
    machine_start = machine()
    raw: dict[str, dict[str, Any]] = {
        s.name: {"off": [], "on": [], "concurrency": [], "ready_s": [], "model": None}
        for s in args.server
    }
    for _ in range(args.passes):
        if args.interleave:
            interleaved_pass(args, payload, raw)
            continue
        for server in args.server:
            with running(serve_command(server), server_env(server), timeout_s=300) as started:
                url, entry = started["url"], raw[server.name]
                entry["ready_s"].append(started["ready_s"])
                entry["model"] = httpx.get(url + "/model", timeout=30).json().get("serving")
                entry["off"].append(sequential(url, payload, server.body, False, args.requests))
                entry["on"].append(sequential(url, payload, server.body, True, args.requests))
                for clients in args.clients:
                    entry["concurrency"].append(
                        concurrent(url, payload, server.body, clients, args.concurrent_requests)
                    )
    servers = {}
    for server in args.server:
        entry = raw[server.name]
        throughput = {}
        for clients in args.clients:
            runs = [c for c in entry["concurrency"] if c["clients"] == clients]
            throughput[str(clients)] = {
                "throughput_rps": round(statistics.mean(r["throughput_rps"] for r in runs), 2),
                "statuses": {
                    k: sum(r["statuses"].get(k, 0) for r in runs)
                    for k in {k for r in runs for k in r["statuses"]}
                },
            }
        servers[server.name] = {
            "python": server.python,
            "bundle": server.bundle,
            "env": server.env,
            "body": server.body,
            "serving": entry["model"],
            "ready_s": entry["ready_s"],
            "proposals_off": summarise(entry["off"]),
            "proposals_on": summarise(entry["on"]),
            "throughput_proposals_off": throughput,
        }
    names = [s.name for s in args.server]
    ratios = {
        f"{names[0]}_over_{other}_p50": {
            mode: round(servers[names[0]][mode]["p50_ms"] / servers[other][mode]["p50_ms"], 2)
            for mode in ("proposals_off", "proposals_on")
        }
        for other in names[1:]
    }
    result = {
        "benchmark": "POST /plan over HTTP, NAVSIM-sized payload, servers side by side",
        "payload": {
            "image_size": args.image_size,
            "jpeg_quality": 90,
            "points": args.points,
            "fields": 6,
        },
        "machine": machine_start,
        "requests_per_pass": args.requests,
        "passes": args.passes,
        "interleaved": args.interleave,
        "servers": servers,
        "ratios": ratios,
    }
    emit(result, args.out)


if __name__ == "__main__":
    main()
