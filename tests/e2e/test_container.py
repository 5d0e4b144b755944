"""Build the Docker image with docker or podman, run it, plan through it, health-check it, stop it.

Skips, with the reason, only where neither engine can run containers.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from artemis_client import ArtemisClient, PlanRequestBuilder

ROOT = Path(__file__).resolve().parents[2]
IMAGE = "localhost/artemis-planner:test"
pytestmark = pytest.mark.container


def _engine() -> tuple[str, list[str]] | None:
    """The engine that can run containers here, with its extra build flags."""
    for name, build_flags in (
        ("docker", []),
        ("podman", ["--network", "host", "--format", "docker", "--pull=never"]),
    ):
        exe = shutil.which(name)
        if exe and subprocess.run([exe, "info"], capture_output=True, timeout=60).returncode == 0:
            return exe, build_flags
    return None


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _run(*args: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def engine() -> tuple[str, list[str]]:
    found = _engine()
    if found is None:
        pytest.skip("neither docker nor podman can run containers on this machine")
    if not (ROOT / "bundles" / "artemis-demo" / "manifest.json").is_file():
        pytest.fail("bundles/artemis-demo is missing: the image bakes the demo bundle in")
    return found


@pytest.fixture(scope="module")
def image(engine: tuple[str, list[str]]) -> str:
    exe, flags = engine
    built = _run(exe, "build", *flags, "-t", IMAGE, str(ROOT), timeout=1500)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    return IMAGE


def test_image_has_no_torch(engine: tuple[str, list[str]], image: str) -> None:
    exe, _ = engine
    probe = _run(
        exe,
        "run",
        "--rm",
        image,
        "python",
        "-c",
        "import importlib.util as u; print(u.find_spec('torch') is None)",
        timeout=120,
    )
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip() == "True"
    user = _run(exe, "run", "--rm", image, "id", "-u", timeout=120)
    assert user.stdout.strip() not in {"", "0"}, "the image must run as a non-root user"


def test_container_serves_plan_and_stops_cleanly(engine: tuple[str, list[str]], image: str) -> None:
    exe, _ = engine
    port = _free_port()
    started = _run(
        exe,
        "run",
        "-d",
        "--network",
        "host",
        "-e",
        f"ARTEMIS_PORT={port}",
        "-e",
        "ARTEMIS_HOST=127.0.0.1",
        image,
        timeout=120,
    )
    assert started.returncode == 0, started.stderr
    container = started.stdout.strip()
    try:
        with ArtemisClient(f"http://127.0.0.1:{port}", timeout_s=60) as client:
            assert client.ready(wait=120)
            rng = np.random.default_rng(0)
            builder = PlanRequestBuilder().ego((6.0, 0.0), (0.0, 0.0), "straight")
            for cam in ("cam_l0", "cam_f0", "cam_r0"):
                builder.camera(cam, rng.integers(0, 255, (270, 480, 3), dtype=np.uint8))
            points = np.concatenate(
                [
                    rng.uniform(-30, 30, (4000, 2)),
                    rng.uniform(-1, 3, (4000, 1)),
                    np.zeros((4000, 3)),
                ],
                axis=1,
            )
            plan = client.plan(builder.lidar(points).options(proposals=True).build())
            assert len(plan.trajectory) == 8
            assert np.isfinite(plan.trajectory_array()).all()
            assert plan.proposals is not None and len(plan.proposals) == len(
                plan.routing[0].weights
            )
        if Path(exe).name == "podman":
            health = _run(exe, "healthcheck", "run", container, timeout=60)
            assert health.returncode == 0, health.stdout + health.stderr
        else:
            for _ in range(60):
                state = json.loads(_run(exe, "inspect", container).stdout)[0]["State"]
                if state.get("Health", {}).get("Status") == "healthy":
                    break
                time.sleep(1)
            assert state["Health"]["Status"] == "healthy"
        stopped = _run(exe, "stop", "-t", "30", container, timeout=90)
        assert stopped.returncode == 0, stopped.stderr
        code = _run(exe, "inspect", "--format", "{{.State.ExitCode}}", container).stdout.strip()
        assert code == "0", f"SIGTERM must end the server cleanly, exit code {code}"
    finally:
        _run(exe, "rm", "-f", container, timeout=60)
    size = _run(exe, "image", "inspect", "--format", "{{.Size}}", image).stdout.strip()
    print(f"\nimage {image}: {int(size) / 2**20:.0f} MiB")
