"""The service as users run it: a real ``artemis serve`` process over HTTP on 127.0.0.1."""

from __future__ import annotations

import base64
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from service_bundle import (
    BundleFiles,
    binary_body,
    load_torch_model,
    offline_plan,
    plan_body,
    poses,
)
from service_server import ServerProcess, serve_until_done

KEY = "e2e-secret-key"
AUTH = {"Authorization": f"Bearer {KEY}"}
MAX_BODY = 2 * 1024 * 1024
MAX_POINTS = 50_000
MAX_SAMPLES = 64
TORCH_ATOL = 1e-3
HEALTH_UNDER_LOAD_S = 1.0  # /healthz stays answerable while /plan saturates the CPUs


@pytest.fixture(scope="module")
def server(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    yield from serve_until_done(
        bundle_files.bundle,
        tmp_path_factory.mktemp("logs") / "server.log",
        ARTEMIS_API_KEY=KEY,
        ARTEMIS_WORKERS="1",
        ARTEMIS_QUEUE_SIZE="1",
        ARTEMIS_MAX_POINTS=str(MAX_POINTS),
        ARTEMIS_MAX_BODY_BYTES=str(MAX_BODY),
        ARTEMIS_MAX_SAMPLES=str(MAX_SAMPLES),
    )


def post(
    server: ServerProcess, body: Any, headers: dict[str, str] | None = None, **kwargs: Any
) -> httpx.Response:
    return httpx.post(
        server.url + "/plan",
        json=body,
        headers=AUTH if headers is None else headers,
        timeout=60.0,
        **kwargs,
    )


def test_trajectory_equals_offline_runtime_and_torch(
    server: ServerProcess, bundle_files: BundleFiles, scene_dir: Path
) -> None:
    import torch

    response = post(server, plan_body(scene_dir, proposals=True))
    assert response.status_code == 200, response.text
    plan = response.json()
    offline, (camera, lidar, status) = offline_plan(bundle_files.bundle, scene_dir, proposals=True)
    exact = {"rtol": 0, "atol": 1e-6}
    np.testing.assert_allclose(poses(plan["trajectory"]), offline.trajectory[0], **exact)
    np.testing.assert_allclose(poses(plan["uncertainty"]), offline.sigma[0], **exact)
    proposals = np.stack([poses(p["trajectory"]) for p in plan["proposals"]])
    np.testing.assert_allclose(proposals, offline.proposals[0], **exact)
    weights = np.array([step["weights"] for step in plan["routing"]])
    np.testing.assert_allclose(weights, offline.router_weights[0], **exact)
    assert [s["top_k"] for s in plan["routing"]] == offline.topk_indices[0].tolist()

    model = load_torch_model(bundle_files.checkpoint)
    with torch.no_grad():
        out = model.propose(*(torch.from_numpy(a) for a in (camera, lidar, status)))
    np.testing.assert_allclose(
        poses(plan["trajectory"]), out["trajectory"][0].numpy(), atol=TORCH_ATOL
    )
    np.testing.assert_allclose(proposals, out["proposals"][0].numpy(), atol=TORCH_ATOL)
    np.testing.assert_allclose(weights, out["router_weights"][0].numpy(), atol=TORCH_ATOL)
    torch_topk = [sorted(s) for s in out["topk_indices"][0].tolist()]
    assert [sorted(s["top_k"]) for s in plan["routing"]] == torch_topk


def test_binary_body_over_http_is_the_json_plan_and_smaller(
    server: ServerProcess, scene_dir: Path
) -> None:
    body = plan_body(scene_dir, proposals=True)
    raw, headers = binary_body(body)
    as_json = post(server, body)
    as_binary = httpx.post(
        server.url + "/plan", content=raw, headers={**AUTH, **headers}, timeout=60.0
    )
    assert as_json.status_code == as_binary.status_code == 200, as_binary.text
    np.testing.assert_array_equal(
        poses(as_binary.json()["trajectory"]), poses(as_json.json()["trajectory"])
    )
    assert as_binary.json()["routing"] == as_json.json()["routing"]
    assert len(raw) < 0.8 * len(json.dumps(body))
    framing = httpx.post(
        server.url + "/plan", content=raw[:-4], headers={**AUTH, **headers}, timeout=60.0
    )
    assert framing.status_code == 400
    assert framing.json()["error"]["code"] == "invalid_binary_body"
    # the serve extras bring uvicorn's C parser, which reads a large body twice as fast as h11
    assert "HTTP parser: httptools" in server.log(tail=None)


def test_shapes_samples_and_experts(server: ServerProcess, scene_dir: Path) -> None:
    before = server.get("/experts", headers=AUTH).json()["routing"]
    plan = post(server, plan_body(scene_dir, proposals=True, samples=3, seed=11)).json()
    assert len(plan["trajectory"]) == 8 and len(plan["routing"]) == 8
    assert {len(s["weights"]) for s in plan["routing"]} == {5}
    assert {len(s["top_k"]) for s in plan["routing"]} == {2}
    assert len(plan["proposals"]) == 5 and len(plan["samples"]) == 3
    same = post(server, plan_body(scene_dir, proposals=True, samples=3, seed=11)).json()
    assert same["samples"] == plan["samples"] and same["trajectory"] == plan["trajectory"]
    after = server.get("/experts", headers=AUTH).json()["routing"]
    command = plan["driving_command"]
    assert after["requests"] == before["requests"] + 2
    assert (
        after["per_command"][command]["decisions"]
        == before["per_command"][command]["decisions"] + 16
    )
    metrics = server.get("/metrics").text
    assert 'artemis_http_requests_total{method="POST",route="/plan",status="200"}' in metrics
    model = server.get("/model").json()
    assert model["digest"] == plan["model"]["digest"] and model["experts"]["top_k"] == 2


def _bad_requests(scene_dir: Path) -> list[tuple[str, dict[str, Any], int, str, str]]:
    body = plan_body(scene_dir)
    text = json.dumps(body)

    def changed(section: str, key: str, value: Any) -> str:
        copy = json.loads(text)
        copy[section][key] = value
        return json.dumps(copy)

    short = base64.b64encode(b"\0" * 13).decode()
    many = base64.b64encode(np.zeros((MAX_POINTS + 1, 3), dtype="<f4").tobytes()).decode()
    return [
        ("invalid JSON", {"content": text[:100]}, 400, "invalid_json", "body"),
        (
            "NaN",
            {"content": changed("ego", "velocity", [12345.5, 0.0]).replace("12345.5", "NaN")},
            422,
            "validation_error",
            "ego.velocity.0",
        ),
        (
            "command",
            {"content": changed("ego", "driving_command", "north")},
            422,
            "validation_error",
            "ego.driving_command",
        ),
        (
            "base64",
            {"content": changed("cameras", "cam_f0", "@@@")},
            422,
            "invalid_base64",
            "cameras.cam_f0",
        ),
        (
            "image",
            {
                "content": changed(
                    "cameras", "cam_r0", base64.b64encode(b"\xff\xd8 not a jpeg").decode()
                )
            },
            422,
            "invalid_image",
            "cameras.cam_r0",
        ),
        (
            "lidar length",
            {"content": changed("lidar", "points", short)},
            422,
            "invalid_lidar",
            "lidar.points",
        ),
        (
            "too many points",
            {"content": changed("lidar", "num_fields", 3).replace(body["lidar"]["points"], many)},
            422,
            "too_many_points",
            "lidar.points",
        ),
        ("too large", {"content": b" " * (MAX_BODY + 1)}, 413, "body_too_large", "exceeds"),
        (
            "too large, streamed",
            {"content": iter([b" " * 65536] * 40)},
            413,
            "body_too_large",
            "exceeds",
        ),
    ]


def test_bad_inputs_get_envelopes_and_server_keeps_serving(
    server: ServerProcess, scene_dir: Path
) -> None:
    for name, request, status, code, field in _bad_requests(scene_dir):
        response = httpx.post(
            server.url + "/plan",
            headers={
                **AUTH,
                "content-type": "application/json",
                "X-Request-ID": f"bad-{len(name)}",
            },
            timeout=30.0,
            **request,
        )
        assert response.status_code == status, (name, response.text)
        error = response.json()["error"]
        assert error["code"] == code and field in error["message"], (name, error)
        assert error["request_id"] == f"bad-{len(name)}", name
        assert server.get("/healthz").status_code == 200
    assert post(server, plan_body(scene_dir)).status_code == 200
    assert server.process.poll() is None


def test_auth(server: ServerProcess, scene_dir: Path) -> None:
    missing = post(server, plan_body(scene_dir), headers={})
    assert missing.status_code == 401 and missing.json()["error"]["code"] == "unauthorized"
    assert (
        post(server, plan_body(scene_dir), headers={"Authorization": "Bearer wrong"}).status_code
        == 401
    )
    assert server.get("/experts").status_code == 401
    assert server.get("/experts", headers=AUTH).status_code == 200
    for open_path in ("/healthz", "/readyz", "/metrics"):
        assert server.get(open_path).status_code == 200, open_path


@pytest.mark.exclusive  # HEALTH_UNDER_LOAD_S needs the cores to itself
def test_overload_answers_503_with_retry_after(server: ServerProcess, scene_dir: Path) -> None:
    body = plan_body(scene_dir, proposals=True, samples=MAX_SAMPLES, seed=1)
    results: list[httpx.Response] = []
    lock = threading.Lock()

    def fire() -> None:
        response = post(server, body)
        with lock:
            results.append(response)

    threads = [threading.Thread(target=fire) for _ in range(6)]
    for thread in threads:
        thread.start()
    probes = []
    while any(thread.is_alive() for thread in threads):
        start = time.perf_counter()
        assert server.get("/healthz").status_code == 200
        probes.append(time.perf_counter() - start)
        time.sleep(0.02)
    for thread in threads:
        thread.join(120)
    assert probes and max(probes) < HEALTH_UNDER_LOAD_S, probes
    statuses = sorted(r.status_code for r in results)
    assert 200 in statuses and 503 in statuses, statuses
    refused = next(r for r in results if r.status_code == 503)
    assert refused.headers["retry-after"] == "1"
    assert refused.json()["error"]["code"] == "overloaded"
    assert post(server, plan_body(scene_dir)).status_code == 200
    assert "artemis_rejected_total" in server.get("/metrics").text


def test_readiness_then_graceful_shutdown(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    process = ServerProcess(
        bundle_files.bundle,
        tmp_path / "server.log",
        ARTEMIS_WARMUP_RUNS="40",
        ARTEMIS_MAX_SAMPLES=str(MAX_SAMPLES),
        ARTEMIS_SHUTDOWN_GRACE_S="30",
    )
    try:
        process.wait_live()
        early = process.get("/readyz")
        assert early.status_code == 503 and early.json()["error"]["code"] == "not_ready"
        assert early.headers["retry-after"] == "1"
        refused = httpx.post(process.url + "/plan", json=plan_body(scene_dir), timeout=30.0)
        assert refused.status_code == 503 and refused.json()["error"]["code"] == "not_ready"
        process.wait_ready()
        outcome: dict[str, Any] = {}

        def slow_request() -> None:
            body = plan_body(scene_dir, proposals=True, samples=MAX_SAMPLES, seed=2)
            outcome["response"] = httpx.post(process.url + "/plan", json=body, timeout=60.0)

        worker = threading.Thread(target=slow_request)
        worker.start()
        deadline = time.monotonic() + 30
        while "artemis_in_flight 1.0" not in process.get("/metrics").text:
            assert time.monotonic() < deadline, "request never became in flight"
            time.sleep(0.005)
        process.terminate()
        worker.join(60)
        assert outcome["response"].status_code == 200, outcome["response"].text
        assert len(outcome["response"].json()["samples"]) == MAX_SAMPLES
        assert process.process.wait(30) == 0, process.log()
        with pytest.raises(httpx.TransportError):
            process.get("/healthz")
        logged = [
            json.loads(line) for line in process.log(tail=None).splitlines() if line.startswith("{")
        ]
        access = [entry for entry in logged if entry["logger"] == "artemis.service.access"]
        assert access and all(entry["path"] not in ("/healthz", "/readyz") for entry in access)
        assert all("request_id" in entry for entry in access)
    finally:
        process.stop()
