"""The container engine and the project's image, for the tests that run the image
(tests/e2e/test_container.py, tests/deploy/test_kube_play.py).

The engine is the first of docker and podman that can really run a container here (probed by
running a trivial one on the image's base); where none can, the tests skip with each engine's
reason, so they fail only on a defect of the image. The image is built once per pytest process
under its own tag, whichever test asks first, and removed when the process ends.
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO_MANIFEST = ROOT / "bundles" / "artemis-demo" / "manifest.json"
BUILD_TIMEOUT_S = 1500


def run(*args: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=timeout)


def base_image() -> str:
    """The runtime stage's base (the last ``FROM``), fully qualified."""
    froms = re.findall(r"^FROM\s+(\S+)", (ROOT / "Dockerfile").read_text(), flags=re.M)
    name = froms[-1]
    first = name.split("/")[0]
    if "/" not in name:
        return f"docker.io/library/{name}"
    return name if "." in first or ":" in first else f"docker.io/{name}"


@dataclass
class Engine:
    exe: str
    build_flags: list[str]
    containers: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return Path(self.exe).name

    def __call__(self, *args: str, timeout: float = 900) -> subprocess.CompletedProcess[str]:
        return run(self.exe, *args, timeout=timeout)

    def size(self, image: str) -> int:
        return int(self("image", "inspect", "--format", "{{.Size}}", image).stdout.strip())


ENGINES = {
    "docker": [],
    # --layers=false: no cached intermediate images left behind; --network host for pip.
    "podman": ["--layers=false", "--network", "host", "--format", "docker", "--pull=never"],
}


def probe(exe: str, base: str) -> str | None:
    """None if ``exe`` runs a container of ``base`` here, else why not."""
    try:
        info = run(exe, "info", timeout=60)
        if info.returncode != 0:
            return f"`{Path(exe).name} info` failed: {(info.stderr or info.stdout).strip()[-300:]}"
        ran = run(exe, "run", "--rm", base, "true", timeout=600)
    except subprocess.TimeoutExpired as exc:
        return f"timed out: {exc}"
    if ran.returncode != 0:
        return f"cannot run {base}: {(ran.stderr or ran.stdout).strip()[-300:]}"
    return None


def engine_or_skip(only: tuple[str, ...] = tuple(ENGINES)) -> Iterator[Engine]:
    """Fixture body: the first engine of ``only`` that runs a container here (its containers
    removed afterwards), else skip with every engine's reason."""
    base, reasons = base_image(), []
    for name in only:
        exe = shutil.which(name)
        if exe is None:
            reasons.append(f"{name}: not installed")
            continue
        why = probe(exe, base)
        if why is None:
            found = Engine(exe, ENGINES[name])
            try:
                yield found
            finally:
                for container in found.containers:
                    found("rm", "-f", container, timeout=120)
            return
        reasons.append(f"{name}: {why}")
    pytest.skip("no container engine can run a container here — " + "; ".join(reasons))


# engine executable → (image tag, the build's failure or "")
_IMAGES = pytest.StashKey[dict[str, tuple[str, str]]]()


def project_image(engine: Engine, config: pytest.Config) -> str:
    """The Dockerfile's image, built by ``engine`` on the first call of this pytest process
    (a failed build is not tried again) and removed when the process ends."""
    if not DEMO_MANIFEST.is_file():
        pytest.fail("bundles/artemis-demo is missing: the image bakes the demo bundle in")
    built = config.stash.setdefault(_IMAGES, {})
    if engine.exe not in built:
        tag = f"localhost/artemis-planner:test-{uuid.uuid4().hex[:12]}"
        config.add_cleanup(lambda: engine("rmi", "-f", tag, timeout=300))
        result = engine("build", *engine.build_flags, "-t", tag, str(ROOT), timeout=BUILD_TIMEOUT_S)
        failure = "" if result.returncode == 0 else result.stdout[-3000:] + result.stderr[-3000:]
        built[engine.exe] = (tag, failure)
    tag, failure = built[engine.exe]
    assert not failure, f"building the image failed:\n{failure}"
    return tag


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_ready(url: str, timeout_s: float) -> float:
    """Seconds until ``/readyz`` answers 200."""
    start = time.perf_counter()
    while time.perf_counter() - start < timeout_s:
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return time.perf_counter() - start
        except httpx.TransportError:
            pass
        time.sleep(0.02)
    raise TimeoutError(f"{url} not ready after {timeout_s} s")
