"""Build the Docker image with docker or podman, run it, plan through it, health-check it, stop it.

The engine and the image come from tests/containers.py: the first engine that can really run a
container here, else the tests skip with each engine's reason, so they fail only on a defect
of the image; the image is built once per pytest process and removed with its containers.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from artemis.demo import plan_scene
from artemis_client import ArtemisClient, request_from_folder

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from containers import Engine, base_image, engine_or_skip, free_port, project_image, wait_ready
from service_bundle import scene_files

ROOT = Path(__file__).resolve().parents[2]
NATIVE_SIZE = (1920, 1080)  # what a NAVSIM client sends
MAX_ADDED_MB = 150.0  # the image may weigh at most its base + this (MB = 10^6 bytes)
MAX_READY_S = 3.0  # from the started container to /readyz 200
HOST_ATOL = 1e-3  # the image's onnxruntime may be another build than the host's
# Its start-up bound (MAX_READY_S) needs quiet cores: `make test` runs it alone.
pytestmark = [pytest.mark.container, pytest.mark.exclusive]


@pytest.fixture(scope="module")
def engine() -> Iterator[Engine]:
    yield from engine_or_skip()


@pytest.fixture(scope="module")
def image(engine: Engine, pytestconfig: pytest.Config) -> str:
    return project_image(engine, pytestconfig)


def test_image_size_is_within_budget(engine: Engine, image: str) -> None:
    base = engine.size(base_image())
    added_mb = (engine.size(image) - base) / 1e6
    print(f"\nimage {image}: base {base / 1e6:.0f} MB + {added_mb:.1f} MB")
    assert added_mb <= MAX_ADDED_MB, f"the image adds {added_mb:.1f} MB to its base"


def test_image_has_no_torch_and_runs_as_non_root(engine: Engine, image: str) -> None:
    probe_torch = "import importlib.util as u; print(u.find_spec('torch') is None)"
    ran = engine("run", "--rm", image, "python", "-c", probe_torch, timeout=120)
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.strip() == "True"
    user = engine("run", "--rm", image, "id", "-u", timeout=120)
    assert user.stdout.strip() not in {"", "0"}, "the image must run as a non-root user"


def locked_versions(lock: Path) -> dict[str, str]:
    """``{normalised name: version}`` of a requirements lock file."""
    pins = {}
    for line in lock.read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    return pins


def test_image_installs_the_serve_lock(engine: Engine, image: str) -> None:
    list_installed = (
        "import importlib.metadata as m, json; "
        "print(json.dumps({d.metadata['Name']: d.version for d in m.distributions()}))"
    )
    ran = engine("run", "--rm", image, "python", "-c", list_installed, timeout=120)
    assert ran.returncode == 0, ran.stderr
    installed = {re.sub(r"[-_.]+", "-", k).lower(): v for k, v in json.loads(ran.stdout).items()}
    locked = locked_versions(ROOT / "requirements" / "serve.lock")
    assert "onnxruntime" in installed and "fastapi" in installed
    unlocked = sorted(set(installed) - set(locked) - {"artemis-planner"})
    assert not unlocked, f"installed in the image but not in requirements/serve.lock: {unlocked}"
    moved = {name: (v, locked[name]) for name, v in installed.items() if locked.get(name, v) != v}
    assert not moved, f"image versions differ from requirements/serve.lock: {moved}"


def test_container_serves_like_the_host_and_stops_cleanly(
    engine: Engine, image: str, tmp_path: Path
) -> None:
    port = free_port()
    started = engine(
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
    container = started.stdout.strip().splitlines()[-1]
    engine.containers.append(container)
    url = f"http://127.0.0.1:{port}"
    ready_s = wait_ready(url, 120)
    print(f"\ncontainer ready {ready_s:.2f} s after it started")
    assert ready_s <= MAX_READY_S, f"start-up to ready took {ready_s:.2f} s"

    scene = scene_files(tmp_path, image_size=NATIVE_SIZE)
    request = request_from_folder(scene).options(proposals=True, perception=True)
    with ArtemisClient(url, timeout_s=60) as client:
        plan = client.plan(request)
    _, host = plan_scene(ROOT / "bundles" / "artemis-demo", scene, threads=1)
    np.testing.assert_allclose(plan.trajectory_array(), host.trajectory_array(), atol=HOST_ATOL)
    assert len(plan.proposals) == len(plan.routing[0].weights) == 5
    assert plan.perception is not None
    assert plan.perception.bev_semantic.class_map().shape == (32, 64)

    if engine.name == "podman":  # no systemd timers here: run the check ourselves
        health = engine("healthcheck", "run", container, timeout=60)
        assert health.returncode == 0, health.stdout + health.stderr
    else:
        state: dict = {}
        for _ in range(60):
            state = json.loads(engine("inspect", container).stdout)[0]["State"]
            if state.get("Health", {}).get("Status") == "healthy":
                break
            time.sleep(1)
        assert state["Health"]["Status"] == "healthy", state.get("Health")
    stopped = engine("stop", "-t", "30", container, timeout=90)
    assert stopped.returncode == 0, stopped.stderr
    code = engine("inspect", "--format", "{{.State.ExitCode}}", container).stdout.strip()
    assert code == "0", f"SIGTERM must end the server cleanly, exit code {code}"
