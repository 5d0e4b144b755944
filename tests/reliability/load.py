"""Load for the reliability suite: a soak of closed-loop clients and an open-loop overload.

Both talk HTTP to a live server on 127.0.0.1, bounded in time, and sample the server process
(RSS, open file descriptors, threads) from ``/proc``. Used by ``test_soak.py`` and
``test_overload.py`` (short) and by ``bench/reliability.py`` (the committed long runs).
"""

from __future__ import annotations

import json
import multiprocessing
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

JSON = {"content-type": "application/json"}


@dataclass(frozen=True)
class Call:
    """One kind of request and the status it must get."""

    name: str
    method: str
    path: str
    status: int
    body: bytes | None = None


def soak_mix(valid: dict[str, Any]) -> list[Call]:
    """What the soak clients send in turn: plans with every option, bad input and reads."""

    def plan(name: str, status: int = 200, **changes: Any) -> Call:
        body = json.loads(json.dumps(valid))
        for section, value in changes.items():
            body[section] = {**body.get(section, {}), **value}
        return Call(name, "POST", "/plan", status, json.dumps(body).encode())

    return [
        plan("plan"),
        Call("experts", "GET", "/experts", 200),
        plan("plan+proposals", options={"proposals": True}),
        plan("plan+samples", options={"samples": 2, "seed": 7}),
        Call("healthz", "GET", "/healthz", 200),
        plan("bad base64", 422, cameras={"cam_f0": "@@@"}),
        plan("bad type", 422, options={"proposals": "yes"}),
        Call("bad json", "POST", "/plan", 400, b'{"ego": '),
        Call("metrics", "GET", "/metrics", 200),
    ]


def process_sample(pid: int) -> dict[str, float]:
    """RSS (MiB), open file descriptors and threads of ``pid``, from /proc."""
    status = dict(
        line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
    )
    return {
        "rss_mib": int(status["VmRSS"].split()[0]) / 1024.0,
        "fds": float(len(list(Path(f"/proc/{pid}/fd").iterdir()))),
        "threads": float(status["Threads"]),
    }


def percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0}
    ms = np.asarray(values) * 1000.0
    return {
        "n": len(values),
        "p50_ms": round(float(np.percentile(ms, 50)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "max_ms": round(float(ms.max()), 2),
    }


def loadavg() -> list[float]:
    return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]


def soak(
    url: str,
    pid: int,
    calls: list[Call],
    clients: int,
    duration_s: float,
    warmup_s: float,
    sample_every_s: float = 1.0,
) -> dict[str, Any]:
    """``clients`` closed-loop clients cycling through ``calls`` for ``duration_s``.

    An error is a transport failure or any status other than the call's own. Growth of RSS
    is measured from the end of the warm-up to the largest sample after it.
    """
    start = time.monotonic()
    deadline = start + duration_s
    lock = threading.Lock()
    counts: Counter[str] = Counter()
    errors: list[str] = []
    plan_latencies: list[float] = []
    samples: list[dict[str, float]] = []

    def client(index: int) -> None:
        with httpx.Client(base_url=url, timeout=120.0, headers=JSON) as http:
            i = index
            while time.monotonic() < deadline:
                call = calls[i % len(calls)]
                i += 1
                sent = time.perf_counter()
                try:
                    response = http.request(call.method, call.path, content=call.body)
                    outcome = response.status_code
                except httpx.HTTPError as exc:
                    outcome = f"{type(exc).__name__}"
                elapsed = time.perf_counter() - sent
                with lock:
                    counts[call.name] += 1
                    if outcome != call.status:
                        errors.append(f"{call.name}: {outcome}")
                    elif call.status == 200 and call.path == "/plan":
                        plan_latencies.append(elapsed)

    def sampler() -> None:
        while time.monotonic() < deadline:
            samples.append({"t_s": round(time.monotonic() - start, 2), **process_sample(pid)})
            time.sleep(sample_every_s)

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    threads.append(threading.Thread(target=sampler))
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(duration_s + 300)
    after = [s for s in samples if s["t_s"] >= warmup_s]
    base = after[0] if after else samples[-1]
    rss_max = max(s["rss_mib"] for s in after) if after else base["rss_mib"]
    return {
        "clients": clients,
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "requests": sum(counts.values()),
        "by_call": dict(counts),
        "errors": len(errors),
        "error_examples": errors[:10],
        "plan_latency": percentiles(plan_latencies),
        "rss_mib_after_warmup": round(base["rss_mib"], 1),
        "rss_mib_max_after_warmup": round(rss_max, 1),
        "rss_growth": round(rss_max / base["rss_mib"] - 1.0, 4),
        "fds_after_warmup": [min(s["fds"] for s in after), max(s["fds"] for s in after)],
        "threads_after_warmup": [
            min(s["threads"] for s in after),
            max(s["threads"] for s in after),
        ],
        "samples": samples,
        "loadavg_end": loadavg(),
    }


def server_side(log_path: Path, path: str, status: int) -> dict[str, float]:
    """Percentiles of the server's own duration (access log: ASGI call to last byte sent)."""
    seconds = []
    for line in log_path.read_text(errors="replace").splitlines():
        if line.startswith("{") and '"artemis.service.access"' in line:
            entry = json.loads(line)
            if entry.get("path") == path and entry.get("status") == status:
                seconds.append(entry["duration_ms"] / 1000.0)
    return percentiles(seconds)


def service_time(url: str, body: bytes, runs: int) -> float:
    """Median seconds of one /plan with nothing else running (after one warm-up)."""
    with httpx.Client(base_url=url, timeout=120.0, headers=JSON) as http:
        http.post("/plan", content=body).raise_for_status()
        times = []
        for _ in range(runs):
            sent = time.perf_counter()
            http.post("/plan", content=body).raise_for_status()
            times.append(time.perf_counter() - sent)
    return float(np.median(times))


def _probe(url: str, paths: list[str], every_s: float, duration_s: float, out: Any) -> None:
    """GET ``paths`` in turn every ``every_s`` for ``duration_s``; sends the timings to ``out``."""
    latencies: dict[str, list[float]] = {path: [] for path in paths}
    errors: list[str] = []
    deadline = time.monotonic() + duration_s
    with httpx.Client(base_url=url, timeout=30.0) as http:
        i = 0
        while time.monotonic() < deadline:
            path = paths[i % len(paths)]
            i += 1
            sent = time.perf_counter()
            ok = http.get(path).status_code == 200
            latencies[path].append(time.perf_counter() - sent)
            if not ok:
                errors.append(f"{path} not 200")
            time.sleep(every_s)
    out.send({"latencies": latencies, "errors": errors})


def overload(
    url: str,
    body: bytes,
    sustainable_rps: float,
    multiple: float,
    duration_s: float,
    probe_every_s: float = 0.05,
    senders: int = 16,
) -> dict[str, Any]:
    """Open-loop ``/plan`` arrivals at ``multiple``× the sustainable rate for ``duration_s``,
    while ``/healthz`` and ``/experts`` are probed in turn every ``probe_every_s``.

    Latency is from the moment a request is sent to its complete answer. Every answer must be
    200 or 503 with ``Retry-After``; anything else (or a transport error) is an error.
    """
    rate = sustainable_rps * multiple
    local = threading.local()
    opened: list[httpx.Client] = []
    lock = threading.Lock()
    by_status: dict[int, list[float]] = {}
    errors: list[str] = []
    missing_retry_after = 0
    probes: dict[str, list[float]] = {"/healthz": [], "/experts": []}

    def send() -> None:
        nonlocal missing_retry_after
        if not hasattr(local, "http"):
            local.http = httpx.Client(base_url=url, timeout=120.0, headers=JSON)
            with lock:
                opened.append(local.http)
        sent = time.perf_counter()
        try:
            response = local.http.post("/plan", content=body)
        except httpx.HTTPError as exc:
            with lock:
                errors.append(type(exc).__name__)
            return
        elapsed = time.perf_counter() - sent
        with lock:
            by_status.setdefault(response.status_code, []).append(elapsed)
            if response.status_code == 503 and "retry-after" not in response.headers:
                missing_retry_after += 1
            if response.status_code not in (200, 503):
                errors.append(str(response.status_code))

    # The prober is a process of its own, so that its timings do not include waiting for the
    # GIL behind the sender threads.
    receiver, sender = multiprocessing.Pipe(duplex=False)
    probe_process = multiprocessing.get_context("fork").Process(
        target=_probe, args=(url, list(probes), probe_every_s, duration_s, sender)
    )
    probe_process.start()
    start = time.perf_counter()
    late: list[float] = []
    with ThreadPoolExecutor(max_workers=senders) as pool:
        n = 0
        while (due := start + n / rate) < start + duration_s:
            now = time.perf_counter()
            if due > now:
                time.sleep(due - now)
            else:
                late.append(now - due)
            pool.submit(send)
            n += 1
    probed = receiver.recv() if receiver.poll(duration_s + 60) else {}
    probe_process.join(60)
    for path, values in probed.get("latencies", {}).items():
        probes[path] += values
    errors += probed.get("errors", [])
    for http in opened:
        http.close()
    refused = by_status.get(503, [])
    return {
        "sustainable_rps": round(sustainable_rps, 2),
        "offered_rps": round(rate, 2),
        "multiple": multiple,
        "duration_s": duration_s,
        "sent": n,
        "statuses": {str(k): len(v) for k, v in sorted(by_status.items())},
        "errors": len(errors),
        "error_examples": errors[:10],
        "refused_503": percentiles(refused),
        "served_200": percentiles(by_status.get(200, [])),
        "missing_retry_after": missing_retry_after,
        "probes": {path: percentiles(values) for path, values in probes.items()},
        "arrivals_late_over_10ms": sum(1 for v in late if v > 0.01),
        "loadavg_end": loadavg(),
    }
