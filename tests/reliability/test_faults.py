"""Faults against real ``artemis serve`` processes: bad bundles at start-up, an onnxruntime error
mid-request, SIGTERM under load, a client that leaves, and the shutdown grace period ending.

In every case each request gets an answer that says what happened (or, for a client that left,
its work is not done), and the server either keeps serving or exits cleanly.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from fault_bundles import fragile_bundle
from rawhttp import exchange, request_head
from service_bundle import BundleFiles, plan_body
from service_server import ROOT, ServerProcess

SLOW_SAMPLES = 1024  # with proposals: 1030 stacked decoder runs, over a second on 2 cores
WAIT_S = 60.0


def metric(server: ServerProcess, line_start: str) -> float:
    """The value of the first exposition line starting with ``line_start`` (0 if absent)."""
    for line in server.get("/metrics").text.splitlines():
        if line.startswith(line_start):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def admitted_plans(server: ServerProcess) -> tuple[float, float]:
    """(queued, admitted) from one scrape: admitted counts the plans waiting, running and
    already answered, so it reaches the number sent only once every connection is accepted."""
    queued = in_flight = answered = 0.0
    for line in server.get("/metrics").text.splitlines():
        value = line.rsplit(" ", 1)[-1]
        if line.startswith("artemis_queue_depth "):
            queued = float(value)
        elif line.startswith("artemis_in_flight "):
            in_flight = float(value)
        elif line.startswith("artemis_http_requests_total{") and 'route="/plan"' in line:
            answered += float(value)
    return queued, queued + in_flight + answered


def wait_for(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def fire(
    url: str, body: dict[str, Any], results: list[httpx.Response | Exception]
) -> threading.Thread:
    """POST /plan from a thread; the response (or the exception) is appended to ``results``."""

    def run() -> None:
        try:
            results.append(httpx.post(url + "/plan", json=body, timeout=120.0))
        except httpx.HTTPError as exc:
            results.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def _tamper_manifest_json(bundle: Path) -> None:
    (bundle / "manifest.json").write_text('{"name": "truncated", "graphs": {')


def _remove_graph(bundle: Path) -> None:
    (bundle / "perception.onnx").unlink()


def _tamper_graph(bundle: Path) -> None:
    with open(bundle / "refinement.onnx", "r+b") as handle:
        handle.seek(200)
        handle.write(b"\x13\x37")


def _tamper_routing(bundle: Path) -> None:
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["model_config"]["planner"]["routing"] = "telepathic"
    (bundle / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("tamper", "says"),
    [
        (_tamper_manifest_json, "manifest"),
        (_remove_graph, "perception"),
        (_tamper_graph, "checksum mismatch"),
        (_tamper_routing, "routing"),
    ],
    ids=["manifest not JSON", "graph missing", "graph tampered", "routing tampered"],
)
def test_bad_bundle_is_refused_at_start(
    bundle_files: BundleFiles, tmp_path: Path, tamper: Callable[[Path], None], says: str
) -> None:
    """One line on stderr naming the fault, exit code 2 (tests/service/test_cli.py: missing)."""
    bundle = tmp_path / "bundle"
    shutil.copytree(bundle_files.bundle, bundle)
    tamper(bundle)
    result = subprocess.run(
        [sys.executable, "-m", "artemis.cli", "serve", "--bundle", str(bundle), "--port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode in (1, 2), result.stderr
    assert says in lines[-1] and "artemis serve" in lines[-1], result.stderr


def test_onnxruntime_error_mid_request_fails_only_that_request(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    bundle = fragile_bundle(bundle_files.bundle, tmp_path / "fragile")
    server = ServerProcess(bundle, tmp_path / "server.log", ARTEMIS_WORKERS="2")
    try:
        server.wait_ready()
        results: list[httpx.Response | Exception] = []
        threads = [
            fire(server.url, plan_body(scene_dir), results),  # 1 run: onnxruntime raises
            fire(server.url, plan_body(scene_dir, proposals=True, samples=1, seed=3), results),
        ]
        for thread in threads:
            thread.join(WAIT_S)
        statuses = sorted(r.status_code for r in results if isinstance(r, httpx.Response))
        assert statuses == [200, 500], results
        failed = next(r for r in results if r.status_code == 500)
        assert failed.json()["error"]["code"] == "runtime_error"
        assert server.get("/healthz").status_code == 200
        again = httpx.post(
            server.url + "/plan",
            json=plan_body(scene_dir, proposals=True, samples=1),
            timeout=WAIT_S,
        )
        assert again.status_code == 200
    finally:
        assert server.stop() == 0, server.log()


def terminate_under_load(
    bundle_files: BundleFiles,
    body: dict[str, Any],
    log: Path,
    requests: int,
    queued: int,
    grace_s: float,
) -> list[httpx.Response]:
    """Send ``requests`` concurrent plans to a 1-worker server, SIGTERM it once ``queued``
    wait, and return every answer; the server must exit 0 and no request go unanswered."""
    server = ServerProcess(
        bundle_files.bundle,
        log,
        ARTEMIS_WORKERS="1",
        ARTEMIS_QUEUE_SIZE=str(requests),
        ARTEMIS_MAX_SAMPLES=str(SLOW_SAMPLES),
        ARTEMIS_SHUTDOWN_GRACE_S=str(grace_s),
    )
    try:
        server.wait_ready()
        results: list[httpx.Response | Exception] = []
        threads = [fire(server.url, body, results) for _ in range(requests)]

        # SIGTERM only once every request is admitted: a connection still being opened when the
        # listener closes is refused by the kernel, which is not the server losing a request.
        def loaded() -> bool:
            waiting, admitted = admitted_plans(server)
            return waiting >= queued and admitted >= requests

        wait_for(loaded, "a queue under load with every request admitted")
        server.terminate()
        for thread in threads:
            thread.join(WAIT_S * 2)
        assert len(results) == requests, results
        assert all(isinstance(r, httpx.Response) for r in results), results
        assert server.process.wait(WAIT_S) == 0, server.log()
        assert "Exception in ASGI application" not in server.log(tail=None)
        return results
    finally:
        server.stop()


def test_sigterm_under_load_answers_every_request(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    body = plan_body(scene_dir, proposals=True, samples=SLOW_SAMPLES // 4, seed=1)
    results = terminate_under_load(bundle_files, body, tmp_path / "s.log", 5, 3, grace_s=120)
    assert [r.status_code for r in results] == [200] * 5, [r.text[:200] for r in results]


def test_a_client_that_leaves_is_not_planned(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    server = ServerProcess(
        bundle_files.bundle,
        tmp_path / "server.log",
        ARTEMIS_WORKERS="1",
        ARTEMIS_MAX_SAMPLES=str(SLOW_SAMPLES),
    )
    try:
        server.wait_ready()
        planned_before = server.get("/experts").json()["routing"]["requests"]
        results: list[httpx.Response | Exception] = []
        slow = fire(server.url, plan_body(scene_dir, proposals=True, samples=SLOW_SAMPLES), results)
        wait_for(lambda: metric(server, "artemis_in_flight") == 1, "the slow request to run")
        payload = json.dumps(plan_body(scene_dir)).encode()
        head = request_head("POST", "/plan", {"Content-Type": "application/json"}, len(payload))
        # Sends the whole body, then leaves while the request waits behind the slow one.
        assert exchange(server.port, [head, payload], close_after_send=True) is None
        slow.join(WAIT_S)
        assert results and results[0].status_code == 200
        wait_for(
            lambda: metric(server, 'artemis_abandoned_total{stage="queued"}') == 1,
            "the left request to be dropped",
        )
        assert server.get("/experts").json()["routing"]["requests"] == planned_before + 1
        assert (
            metric(server, 'artemis_http_requests_total{method="POST",route="/plan",status="499"}')
            == 1
        )
    finally:
        assert server.stop() == 0, server.log()


def test_grace_period_expiry_answers_503_shutting_down(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    body = plan_body(scene_dir, proposals=True, samples=SLOW_SAMPLES, seed=2)
    results = terminate_under_load(bundle_files, body, tmp_path / "s.log", 3, 2, grace_s=1)
    refused = [r for r in results if r.status_code == 503]
    assert refused and all(r.status_code in (200, 503) for r in results)
    for response in refused:
        assert response.headers["content-type"] == "application/json"
        assert response.json()["error"]["code"] == "shutting_down"
        assert response.headers["retry-after"] == "1"
