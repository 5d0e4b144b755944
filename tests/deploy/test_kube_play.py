"""The base Deployment's pod spec, as written, runs the project's image under ``podman kube play``:
its probes answer, the API key comes from the Secret, the process is the image's non-root user
without privileges, the root filesystem is read-only with /tmp writable, the threads follow
the CPU limit, and SIGTERM ends it cleanly.

Only what one host needs changes: one replica; the host's network, on 127.0.0.1 at a free
port (no port mappings there: the ports list goes and the probes name the port by number);
this test's image tag and a Secret of its own. Skips, with the reason, where podman cannot run
a container.
"""

from __future__ import annotations

import base64
import copy
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
from deploy_manifests import BASE, ROOT, by_kind, container, env_of, rendered

from artemis.service.settings import ENV_NAMES
from artemis_client import ArtemisClient, request_from_folder

sys.path.insert(0, str(ROOT / "tests"))

from containers import Engine, engine_or_skip, free_port, project_image, wait_ready

pytestmark = [pytest.mark.container, pytest.mark.exclusive]
API_KEY = "kube-play-" + uuid.uuid4().hex


@pytest.fixture(scope="module")
def engine() -> Iterator[Engine]:
    yield from engine_or_skip(only=("podman",))  # `kube play` is podman's


@pytest.fixture(scope="module")
def image(engine: Engine, pytestconfig: pytest.Config) -> str:
    return project_image(engine, pytestconfig)


def local_deployment(image: str, port: int, secret: str) -> dict[str, Any]:
    """The base Deployment for one host: one replica on 127.0.0.1:``port``, ``image``."""
    deployment = copy.deepcopy(by_kind(rendered(BASE), "Deployment"))
    deployment["metadata"]["name"] = f"artemis-kube-{uuid.uuid4().hex[:8]}"
    deployment["spec"]["replicas"] = 1
    planner = container(deployment)
    planner["image"] = image
    # The host's network has no port mappings: the ports go, the probes name the port.
    del planner["ports"]
    for kind in ("startupProbe", "readinessProbe", "livenessProbe"):
        planner[kind]["httpGet"]["port"] = port
    for entry in planner["env"]:
        if entry["name"] == ENV_NAMES["port"]:
            entry["value"] = str(port)
        elif entry["name"] == ENV_NAMES["host"]:
            entry["value"] = "127.0.0.1"
        elif entry["name"] == ENV_NAMES["api_key"]:
            entry["valueFrom"]["secretKeyRef"]["name"] = secret
    return deployment


class Played:
    """A Deployment under ``podman kube play``; ``down()`` removes its pod and Secret."""

    def __init__(self, engine: Engine, image: str, folder: Path) -> None:
        self.engine = engine
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.secret = f"artemis-api-key-{uuid.uuid4().hex[:8]}"
        self.deployment = local_deployment(image, self.port, self.secret)
        self.file = folder / "deployment.yaml"
        self.file.write_text(yaml.safe_dump(self.deployment))
        # podman's Secret for a secretKeyRef: a JSON object of base64 values.
        key_ref = env_of(container(self.deployment))[ENV_NAMES["api_key"]]["secretKeyRef"]
        data = {key_ref["key"]: base64.b64encode(API_KEY.encode()).decode()}
        (folder / "secret.json").write_text(json.dumps(data))
        self.pod = f"{self.deployment['metadata']['name']}-pod-0"
        self.container = f"{self.pod}-{container(self.deployment)['name']}"
        self.output = ""

    def play(self) -> None:
        created = self.engine(
            "secret", "create", self.secret, str(self.file.parent / "secret.json")
        )
        assert created.returncode == 0, created.stderr
        played = self.engine("kube", "play", "--network", "host", str(self.file), timeout=300)
        self.output = played.stdout + played.stderr
        assert played.returncode == 0, self.output

    def exec(self, *command: str) -> subprocess.CompletedProcess[str]:
        return self.engine("exec", self.container, *command, timeout=60)

    def logs(self) -> str:
        ran = self.engine("logs", self.container, timeout=60)
        return (ran.stdout + ran.stderr)[-4000:]

    def down(self) -> None:
        self.engine("kube", "down", str(self.file), timeout=300)
        self.engine("secret", "rm", self.secret, timeout=60)


@pytest.fixture(scope="module")
def played(
    engine: Engine, image: str, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Played]:
    pod = Played(engine, image, tmp_path_factory.mktemp("kube-play"))
    try:
        pod.play()
        startup = container(pod.deployment)["startupProbe"]
        budget_s = startup["periodSeconds"] * startup["failureThreshold"]
        try:
            wait_ready(pod.url, budget_s)
        except TimeoutError as exc:
            pytest.fail(f"{exc}\n{pod.output}\n{pod.logs()}")
        yield pod
    finally:
        pod.down()


def test_the_probes_answer(played: Played) -> None:
    planner = container(played.deployment)
    for kind in ("startupProbe", "readinessProbe", "livenessProbe"):
        probe = planner[kind]["httpGet"]
        assert httpx.get(played.url + probe["path"], timeout=5).status_code == 200, kind


def test_plans_need_the_key_from_the_secret(played: Played) -> None:
    request = request_from_folder(ROOT / "examples" / "scene")
    assert httpx.post(played.url + "/plan", json={}, timeout=10).status_code == 401
    with ArtemisClient(played.url, api_key=API_KEY, timeout_s=60) as client:
        plan = client.plan(request)
    assert plan.trajectory_array().shape == (8, 3)


def test_the_process_is_the_image_user_without_privileges(played: Played) -> None:
    security = played.deployment["spec"]["template"]["spec"]["securityContext"]
    assert played.exec("id", "-u").stdout.strip() == str(security["runAsUser"])
    status = dict(
        line.split(":\t", 1) for line in played.exec("cat", "/proc/1/status").stdout.splitlines()
    )
    assert status["Uid"].split()[0] == str(security["runAsUser"]), "PID 1 is the server"
    assert status["NoNewPrivs"].strip() == "1"
    assert int(status["CapEff"], 16) == 0 and int(status["CapBnd"], 16) == 0
    assert status["Seccomp"].strip() == "2", "a seccomp filter is in force"


def test_the_root_filesystem_is_read_only_and_tmp_writable(played: Played) -> None:
    inspect = played.engine(
        "inspect", "--format", "{{.HostConfig.ReadonlyRootfs}}", played.container
    )
    assert inspect.stdout.strip() == "true"
    denied = played.exec("touch", "/opt/artemis/written")
    assert denied.returncode != 0 and "Read-only file system" in denied.stderr
    assert played.exec("touch", "/tmp/written").returncode == 0


def test_the_threads_follow_the_cpu_limit(played: Played) -> None:
    limit = int(container(played.deployment)["resources"]["limits"]["cpu"])
    serving = httpx.get(played.url + "/model", timeout=10).json()["serving"]
    assert serving["available_cpus"] == min(limit, len(os.sched_getaffinity(0)))


def test_sigterm_ends_the_pod_cleanly(played: Played) -> None:
    grace = played.deployment["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
    stopped = played.engine("pod", "stop", "-t", str(grace), played.pod, timeout=grace + 60)
    assert stopped.returncode == 0, stopped.stderr
    code = played.engine("inspect", "--format", "{{.State.ExitCode}}", played.container)
    assert code.stdout.strip() == "0", played.logs()
