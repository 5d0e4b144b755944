"""Two replicas behind HAProxy, replaced one after the other under steady load, as a rolling
update does: does any request fail or get lost, and what happens to latency?

Two ``artemis serve`` processes (the demo bundle, one intra-op thread each) on 127.0.0.1
stand behind HAProxy, which health-checks ``GET /readyz``. Concurrent SDK clients
(``ArtemisClient``, no retries of their own, so that every failure counts) plan the example
scene with each driving command in turn through HAProxy, closed loop. After a steady phase
each replica in turn is taken out, sent SIGTERM, drained, replaced by a new process on its
port and waited for until HAProxy sees it up, in one of two ways:

- ``sigterm``: SIGTERM alone. The draining server has closed its listening socket: HAProxy's
  connections to it are refused and retried on the other replica (every request opens its own
  server connection, so none was already sent), and its health check takes the replica out;
- ``prestop``: as Kubernetes does with the manifests' preStop pause: the replica is set to
  drain on HAProxy's runtime API first (no new requests), SIGTERM follows after a pause.

Every answer is compared with the answer of a single replica to the same request, taken
before the load starts. Reported per mode: requests ok / failed / lost (sent, never answered)
/ mismatched, HAProxy's retries and redispatches, p50 / p99 / max latency of the steady phase
and of the roll, and each replacement's timings. JSON to ``bench/results/rolling_restart.json``.

    .venv/bin/python bench/bench_rolling_restart.py [--clients 4] [--steady-s 10]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from http_server import ROOT, free_port
from results_io import emit, machine

from artemis_client import ArtemisClient, request_from_folder
from artemis_client._core import RetryPolicy
from artemis_client.models import PlanRequest

BUNDLE = ROOT / "bundles" / "artemis-demo"
SCENE = ROOT / "examples" / "scene"
COMMANDS = ("left", "straight", "right")
MODES = ("sigterm", "prestop")
ATOL = 1e-6  # answers must match a single replica's within this (metres, radians)
BACKEND = "replicas"
START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 60.0
REQUEST_TIMEOUT_S = 30.0
MAX_REQUESTS_PER_CLIENT = 5000  # a bound besides the phases' durations


def artemis_command() -> str:
    """The ``artemis`` entry point beside this interpreter (``.venv/bin/artemis``)."""
    return str(Path(sys.executable).with_name("artemis"))


class Replica:
    """One ``artemis serve`` process on 127.0.0.1:``port``, its log in ``log_path``."""

    def __init__(self, port: int, log_path: Path, shutdown_grace_s: float) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.log_path = log_path
        env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "ARTEMIS_THREADS": "1",
            "ARTEMIS_EXPERT_PARALLELISM": "1",
            "ARTEMIS_SHUTDOWN_GRACE_S": str(shutdown_grace_s),
        }
        env.pop("ARTEMIS_API_KEY", None)
        command = [artemis_command(), "serve", "--bundle", str(BUNDLE)]
        command += ["--host", "127.0.0.1", "--port", str(port)]
        with open(log_path, "ab") as log:
            self.process = subprocess.Popen(
                command, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT
            )

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        with ArtemisClient(self.url, timeout_s=5) as client:
            deadline = time.monotonic() + timeout_s
            while not client.ready():
                if self.process.poll() is not None:
                    raise RuntimeError(f"replica :{self.port} exited: {self.log_tail()}")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"replica :{self.port} not ready: {self.log_tail()}")
                time.sleep(0.05)

    def terminate(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)

    def wait_exit(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(10)
            return -9

    def cpu_s(self) -> float:
        """CPU seconds the process has used (user + system, /proc)."""
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def peak_rss_mb(self) -> float:
        status = Path(f"/proc/{self.process.pid}/status").read_text()
        return round(int(status.split("VmHWM:")[1].split()[0]) / 1024, 1)

    def log_tail(self, chars: int = 3000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:]


HAPROXY_CONFIG = """\
global
    maxconn 512
    stats socket {socket} mode 600 level admin
defaults
    mode http
    timeout connect 1s
    timeout client 60s
    timeout server 60s
    timeout check 2s
    # A connection that fails (refused: the replica is gone) is tried again, on another
    # replica: a request that was sent is never sent twice.
    retries 3
    option redispatch 1
frontend planner
    bind 127.0.0.1:{port}
    default_backend {backend}
backend {backend}
    balance leastconn
    # A new server connection for every request: a replica that starts draining refuses it
    # (retried above), where a pooled keep-alive connection it closes could lose a request.
    option http-server-close
    option httpchk
    http-check send meth GET uri /readyz
    http-check expect status 200
    default-server check inter {inter_ms}ms fall {fall} rise {rise}
{servers}
"""


class HAProxy:
    """HAProxy in front of the replicas' ports, with its runtime API on a Unix socket."""

    def __init__(
        self, folder: Path, ports: Sequence[int], inter_ms: int = 250, fall: int = 2, rise: int = 2
    ) -> None:
        executable = shutil.which("haproxy")
        if executable is None:
            raise FileNotFoundError("haproxy is not installed (apt-get install haproxy)")
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.socket = folder / "haproxy.sock"
        self.names = [f"r{i}" for i in range(len(ports))]
        servers = "\n".join(f"    server {n} 127.0.0.1:{p}" for n, p in zip(self.names, ports))
        self.config = HAPROXY_CONFIG.format(
            socket=self.socket,
            port=self.port,
            backend=BACKEND,
            inter_ms=inter_ms,
            fall=fall,
            rise=rise,
            servers=servers,
        )
        self.check = {"path": "/readyz", "inter_ms": inter_ms, "fall": fall, "rise": rise}
        version = subprocess.run([executable, "-v"], capture_output=True, text=True, timeout=30)
        self.version = version.stdout.splitlines()[0] if version.stdout else "unknown"
        self.log_path = folder / "haproxy.log"
        # The configuration is read from stdin: -db keeps HAProxy in the foreground.
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(
                [executable, "-db", "-f", "/dev/stdin"],
                stdin=subprocess.PIPE,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        self.process.stdin.write(self.config.encode())
        self.process.stdin.close()

    def command(self, line: str) -> str:
        """One runtime API command's answer."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(5)
            sock.connect(str(self.socket))
            sock.sendall(line.encode() + b"\n")
            chunks = []
            while chunk := sock.recv(65536):
                chunks.append(chunk)
        return b"".join(chunks).decode()

    def stats(self) -> dict[str, dict[str, str]]:
        """``show stat`` by proxy/server name (``planner/FRONTEND``, ``replicas/r0`` ...)."""
        text = self.command("show stat").lstrip("# ")
        return {f"{r['pxname']}/{r['svname']}": r for r in csv.DictReader(io.StringIO(text))}

    def status(self, server: str) -> str:
        return self.stats()[f"{BACKEND}/{server}"]["status"]

    def wait_started(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.stats()
                return
            except OSError:
                if self.process.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"haproxy did not start: {self.log_path.read_text()}"
                    ) from None
                time.sleep(0.05)

    def wait_status(self, server: str, wanted: str, timeout_s: float = START_TIMEOUT_S) -> None:
        """Until ``server``'s status is ``wanted`` (``UP``) or starts with it (``DOWN``)."""
        deadline = time.monotonic() + timeout_s
        while not self.status(server).startswith(wanted):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{server} not {wanted}: {self.status(server)}")
            time.sleep(0.02)

    def set_state(self, server: str, state: str) -> None:
        answer = self.command(f"set server {BACKEND}/{server} state {state}").strip()
        if answer:
            raise RuntimeError(f"haproxy: {answer}")

    def counters(self) -> dict[str, Any]:
        """Requests the frontend took, its 5xx, and the backend's retries and errors."""
        stats = self.stats()
        front, back = stats["planner/FRONTEND"], stats[f"{BACKEND}/BACKEND"]

        def number(row: dict[str, str], key: str) -> int:
            return int(row.get(key) or 0)

        return {
            "frontend_requests": number(front, "req_tot"),
            "frontend_5xx": number(front, "hrsp_5xx"),
            "retries": number(back, "wretr"),
            "redispatches": number(back, "wredis"),
            "connection_errors": number(back, "econ"),
            "response_errors": number(back, "eresp"),
        }

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)


@dataclass
class Outcome:
    """One request through the load balancer."""

    started: float
    latency_s: float
    variant: int
    error: str = ""
    deviation: float = 0.0  # max |trajectory − the single replica's|


@dataclass
class Load:
    """Closed-loop SDK clients through ``url``, each cycling through the request variants."""

    url: str
    requests: list[PlanRequest]
    references: list[np.ndarray]
    clients: int
    retries: int = 0
    stop: threading.Event = field(default_factory=threading.Event)
    outcomes: list[Outcome] = field(default_factory=list)
    sent: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> None:
        self.threads = [
            threading.Thread(target=self._client, args=(i,), daemon=True)
            for i in range(self.clients)
        ]
        for thread in self.threads:
            thread.start()

    def _client(self, index: int) -> None:
        retry = RetryPolicy(max_retries=self.retries)
        with ArtemisClient(self.url, timeout_s=REQUEST_TIMEOUT_S, retry=retry) as client:
            for n in range(MAX_REQUESTS_PER_CLIENT):
                if self.stop.is_set():
                    return
                variant = (index + n) % len(self.requests)
                with self.lock:
                    self.sent += 1
                started = time.perf_counter()
                try:
                    plan = client.plan(self.requests[variant])
                except Exception as exc:
                    outcome = Outcome(started, time.perf_counter() - started, variant, repr(exc))
                else:
                    difference = plan.trajectory_array() - self.references[variant]
                    deviation = float(np.abs(difference).max())
                    outcome = Outcome(
                        started, time.perf_counter() - started, variant, "", deviation
                    )
                with self.lock:
                    self.outcomes.append(outcome)

    def finish(self, timeout_s: float = REQUEST_TIMEOUT_S + 10) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join(timeout_s)


def latency_ms(outcomes: list[Outcome]) -> dict[str, float]:
    values = np.asarray([o.latency_s * 1000.0 for o in outcomes if not o.error])
    if values.size == 0:
        return {"n": 0}
    return {
        "n": int(values.size),
        "p50": round(float(np.percentile(values, 50)), 1),
        "p99": round(float(np.percentile(values, 99)), 1),
        "max": round(float(values.max()), 1),
    }


def plan_requests() -> list[PlanRequest]:
    """The example scene with each driving command."""
    ego = json.loads((SCENE / "scene.json").read_text())["ego"]
    return [
        request_from_folder(SCENE).ego(ego["velocity"], ego["acceleration"], command).build()
        for command in COMMANDS
    ]


def single_replica_answers(url: str, requests: list[PlanRequest]) -> list[np.ndarray]:
    with ArtemisClient(url, timeout_s=REQUEST_TIMEOUT_S) as client:
        return [client.plan(request).trajectory_array() for request in requests]


def replace(
    lb: HAProxy,
    replicas: list[Replica],
    index: int,
    mode: str,
    folder: Path,
    pause_s: float,
    grace_s: float,
) -> dict[str, Any]:
    """Replace replica ``index`` as a rolling update does; the timings of each step."""
    name, old = lb.names[index], replicas[index]
    start = time.perf_counter()
    steps: dict[str, Any] = {"replica": name}
    if mode == "prestop":
        lb.set_state(name, "drain")
        time.sleep(pause_s)
        steps["paused_s"] = pause_s
    terminated = time.perf_counter()
    old.terminate()
    if mode == "sigterm":
        lb.wait_status(name, "DOWN")
        steps["down_after_sigterm_s"] = round(time.perf_counter() - terminated, 3)
    steps["exit_code"] = old.wait_exit()
    steps["drained_after_sigterm_s"] = round(time.perf_counter() - terminated, 3)
    started = time.perf_counter()
    new = Replica(old.port, folder / f"{name}-{mode}-new.log", grace_s)
    replicas[index] = new
    new.wait_ready()
    steps["new_ready_after_start_s"] = round(time.perf_counter() - started, 3)
    if mode == "prestop":
        lb.set_state(name, "ready")
    lb.wait_status(name, "UP")
    steps["new_up_after_sigterm_s"] = round(time.perf_counter() - terminated, 3)
    steps["total_s"] = round(time.perf_counter() - start, 3)
    return steps


def run_roll(
    mode: str,
    clients: int = 4,
    steady_s: float = 10.0,
    settle_s: float = 2.0,
    pause_s: float = 1.0,
    grace_s: float = 30.0,
    replicas_count: int = 2,
    folder: Path | None = None,
) -> dict[str, Any]:
    """One rolling restart of ``replicas_count`` replicas under load; its record."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    scratch = tempfile.TemporaryDirectory(prefix="artemis-roll-") if folder is None else None
    work = Path(scratch.name) if scratch else folder
    ports = [free_port() for _ in range(replicas_count)]
    replicas = [Replica(p, work / f"r{i}-{mode}.log", grace_s) for i, p in enumerate(ports)]
    lb: HAProxy | None = None
    load: Load | None = None
    try:
        for replica in replicas:
            replica.wait_ready()
        requests = plan_requests()
        references = single_replica_answers(replicas[0].url, requests)
        lb = HAProxy(work, ports)
        lb.wait_started()
        for name in lb.names:
            lb.wait_status(name, "UP")
        load = Load(lb.url, requests, references, clients)
        load.start()
        steady_start, cpu_start = time.perf_counter(), sum(r.cpu_s() for r in replicas)
        time.sleep(steady_s)
        steady_cpu_s = sum(r.cpu_s() for r in replicas) - cpu_start
        peak_rss_mb = max(r.peak_rss_mb() for r in replicas)
        roll_start = time.perf_counter()
        steps = [
            replace(lb, replicas, i, mode, work, pause_s, grace_s) for i in range(replicas_count)
        ]
        roll_end = time.perf_counter()
        time.sleep(settle_s)
        load.finish()
        with load.lock:
            outcomes = list(load.outcomes)
            sent = load.sent
        counters = lb.counters()
    finally:
        if load is not None:
            load.finish()
        if lb is not None:
            lb.stop()
        for replica in replicas:
            replica.terminate()
        for replica in replicas:
            replica.wait_exit()
        if scratch is not None:
            scratch.cleanup()
    failed = [o for o in outcomes if o.error]
    answered = [o for o in outcomes if not o.error]
    errors: dict[str, int] = {}
    for outcome in failed:
        errors[outcome.error[:200]] = errors.get(outcome.error[:200], 0) + 1
    steady = [o for o in answered if o.started < roll_start]
    steady_done = [o for o in answered if steady_start <= o.started + o.latency_s < roll_start]
    rolling = [o for o in answered if roll_start <= o.started < roll_end]
    return {
        "mode": mode,
        "requests": sent,
        "ok": len(answered),
        "failed": len(failed),
        "lost": sent - len(outcomes),
        "errors": errors,
        "mismatched": sum(bool(o.deviation > ATOL) for o in answered),
        "max_deviation": float(max((o.deviation for o in answered), default=0.0)),
        "bit_identical": sum(bool(o.deviation == 0.0) for o in answered),
        "latency_ms": {"steady": latency_ms(steady), "roll": latency_ms(rolling)},
        "roll_s": round(roll_end - roll_start, 3),
        "steady_throughput_rps": round(len(steady_done) / (roll_start - steady_start), 2),
        # What a plan costs the replicas in CPU, and their memory (sizing the pods' requests).
        "replica_cpu_ms_per_plan": round(1000 * steady_cpu_s / max(1, len(steady_done)), 1),
        "replica_peak_rss_mb": peak_rss_mb,
        "replacements": steps,
        "haproxy": counters,
        "setup": {
            "replicas": replicas_count,
            "clients": clients,
            "client_retries": 0,
            "steady_s": steady_s,
            "settle_s": settle_s,
            "prestop_pause_s": pause_s if mode == "prestop" else None,
            "shutdown_grace_s": grace_s,
            "health_check": lb.check if lb else None,
            "haproxy": lb.version if lb else None,
            "haproxy_config": lb.config if lb else None,
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--steady-s", type=float, default=10.0)
    parser.add_argument("--pause-s", type=float, default=1.0, help="prestop mode's pause")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/rolling_restart.json")
    args = parser.parse_args(argv)
    record = machine(
        bundle="bundles/artemis-demo",
        request="examples/scene, driving commands left/straight/right in turn",
        replica="artemis serve, ARTEMIS_THREADS=1, ARTEMIS_WORKERS=1, 127.0.0.1",
    )
    result = {"machine": record, "match_tolerance": ATOL}
    result["modes"] = {
        mode: run_roll(mode, args.clients, args.steady_s, pause_s=args.pause_s)
        for mode in args.modes
    }
    emit(result, args.out, headline="modes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
