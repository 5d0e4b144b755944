"""A real ``artemis serve`` process on 127.0.0.1 at a free port, for end-to-end tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ServerProcess:
    """``python -m artemis.cli serve`` with ``ARTEMIS_*`` settings; logs go to a file."""

    def __init__(self, bundle: Path, log_path: Path, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = log_path
        environ = {**os.environ, "OMP_NUM_THREADS": "1", "ARTEMIS_THREADS": "1", **env}
        self._log = open(log_path, "wb")  # noqa: SIM115 — closed in stop()
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "artemis.cli",
                "serve",
                "--bundle",
                str(bundle),
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
            ],
            cwd=ROOT,
            env=environ,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    def log(self, tail: int | None = 4000) -> str:
        text = self.log_path.read_text(errors="replace")
        return text if tail is None else text[-tail:]

    def get(self, path: str, **kwargs) -> httpx.Response:
        return httpx.get(self.url + path, timeout=10.0, **kwargs)

    def wait_live(self, timeout_s: float = START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if self.get("/healthz").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise TimeoutError(f"server not live after {timeout_s} s:\n{self.log()}")

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        self.wait_live(timeout_s)
        deadline = time.monotonic() + timeout_s
        while self.get("/readyz").status_code != 200:
            if time.monotonic() > deadline:
                raise TimeoutError(f"server not ready after {timeout_s} s:\n{self.log()}")
            time.sleep(0.05)

    def terminate(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)

    def stop(self) -> int:
        self.terminate()
        try:
            code = self.process.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait(STOP_TIMEOUT_S)
        self._log.close()
        return code


def serve_until_done(bundle: Path, log_path: Path, **env: str) -> Iterator[ServerProcess]:
    """Fixture body: a ready server, stopped afterwards, which must then exit 0."""
    process = ServerProcess(bundle, log_path, **env)
    try:
        process.wait_ready()
        yield process
    finally:
        code = process.stop()
    assert code == 0, process.log()
