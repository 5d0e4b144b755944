"""The HTTP floor under ``POST /plan``: what uvicorn and httpx alone take for a NAVSIM-sized body.

A bare ASGI app (no FastAPI, no model) on uvicorn reads the whole body and answers a few bytes
of JSON; the client encodes the binary ``/plan`` body of a synthetic frame per request (three
JPEG cameras at ``--image-size``, 100k LiDAR points × 6 fields) exactly as
``bench_serving.py`` does, and times the encoding and the POST apart. That is the part of a
plan's latency no model or service change can remove on this stack. With ``httptools``
importable, uvicorn's C parser is measured beside h11. JSON to ``bench/results/http_floor.json``.

    .venv/bin/python bench/bench_http_floor.py
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import httpx
from bench_serving import scene_payload
from http_server import ROOT, running
from results_io import emit, machine

APP = """
import sys, uvicorn

async def app(scope, receive, send):
    if scope["type"] != "http":
        return
    size, more = 0, True
    while more:
        message = await receive()
        size += len(message.get("body", b""))
        more = message.get("more_body", False)
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"application/json")]})
    await send({"type": "http.response.body", "body": b'{"bytes": %d}' % size})

uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), http=sys.argv[2],
            log_level="warning", access_log=False)
"""


def measure(http: str, sizes: list[str], requests: int) -> dict[str, dict[str, float]]:
    out = {}
    command = [sys.executable, "-c", APP, "{port}", http]
    with running(command, {}) as server, httpx.Client(timeout=60) as client:
        for size in sizes:
            width, height = map(int, size.split("x"))
            payload = scene_payload(width, height, 100_000)
            url = server["url"] + "/plan"
            for _ in range(5):
                client.post(url, **payload.request("binary", False)).raise_for_status()
            encode, post = [], []
            for _ in range(requests):
                t0 = time.perf_counter()
                request = payload.request("binary", False)
                t1 = time.perf_counter()
                client.post(url, **request).raise_for_status()
                t2 = time.perf_counter()
                encode.append((t1 - t0) * 1e3)
                post.append((t2 - t1) * 1e3)
            out[size] = {
                "body_mb": len(request["content"]) / 1e6,
                "encode_p50_ms": round(statistics.median(encode), 3),
                "post_p50_ms": round(statistics.median(post), 3),
                "post_p95_ms": round(sorted(post)[int(0.95 * (len(post) - 1))], 3),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["1920x1080", "640x360"])
    parser.add_argument("--requests", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/http_floor.json")
    args = parser.parse_args(argv)
    parsers = ["h11"] + (["httptools"] if importlib.util.find_spec("httptools") else [])
    machine_start = machine()
    rounds: dict[str, list[dict[str, dict[str, float]]]] = {}
    for _ in range(args.rounds):
        for http in parsers:
            rounds.setdefault(http, []).append(measure(http, args.sizes, args.requests))
    report = {
        "benchmark": "bare uvicorn app: POST of the binary /plan body, no service, no model",
        "machine": machine_start,
        "requests_per_round": args.requests,
        "parsers": rounds,
    }
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
