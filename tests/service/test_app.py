"""The app in-process (real bundle, real onnxruntime): contract, bad input, diagnostics."""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_bundle import BundleFiles, plan_body, png_b64, wait_ready

from artemis.service.app import create_app
from artemis.service.settings import ServiceSettings

MAX_POINTS = 50_000
MAX_BODY = 2 * 1024 * 1024
MAX_SAMPLES = 4


@pytest.fixture(scope="module")
def client(bundle_files: BundleFiles) -> Iterator[TestClient]:
    settings = ServiceSettings(
        bundle=bundle_files.bundle,
        threads=1,
        max_points=MAX_POINTS,
        max_body_bytes=MAX_BODY,
        max_samples=MAX_SAMPLES,
    )
    with TestClient(create_app(settings)) as test_client:
        wait_ready(test_client)
        yield test_client


def test_plan_contract(client: TestClient, scene_dir: Path) -> None:
    body = plan_body(scene_dir, proposals=True, samples=2, seed=7)
    response = client.post("/plan", json=body, headers={"X-Request-ID": "req-1"})
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["request_id"] == "req-1" == response.headers["x-request-id"]
    assert [p["t"] for p in plan["trajectory"]] == [0.5 * (i + 1) for i in range(8)]
    assert len(plan["uncertainty"]) == 8 and all(p["x"] > 0 for p in plan["uncertainty"])
    assert len(plan["routing"]) == 8
    for step in plan["routing"]:
        assert len(step["weights"]) == 5 and len(step["top_k"]) == 2
        assert sum(step["weights"]) == pytest.approx(1.0, abs=1e-4)
        assert step["experts"] == [f"expert_{k}" for k in step["top_k"]]
    assert [p["expert"] for p in plan["proposals"]] == [f"expert_{i}" for i in range(5)]
    assert all(len(p["trajectory"]) == 8 for p in plan["proposals"])
    assert len(plan["samples"]) == 2 and all(len(s) == 8 for s in plan["samples"])
    for stage in ("decode", "features", "perception", "decoder", "refinement", "total"):
        assert plan["timing_ms"][stage] >= 0
    manifest = client.get("/model").json()
    assert plan["model"] == {
        "name": manifest["name"],
        "version": manifest["version"],
        "digest": manifest["digest"],
    }
    again = client.post("/plan", json=body).json()
    assert again["samples"] == plan["samples"] and again["trajectory"] == plan["trajectory"]
    other = client.post("/plan", json=plan_body(scene_dir, samples=2, seed=8)).json()
    assert other["samples"] != plan["samples"] and other["proposals"] is None


def test_experts_counts_grow(client: TestClient, scene_dir: Path) -> None:
    before = client.get("/experts").json()
    assert before["layout"]["num_private"] == 5 and before["layout"]["top_k"] == 2
    body = plan_body(scene_dir)
    assert client.post("/plan", json=body).status_code == 200
    after = client.get("/experts").json()["routing"]
    assert after["requests"] == before["routing"]["requests"] + 1
    activations = sum(e["activations"] for e in after["overall"]["experts"])
    previous = sum(e["activations"] for e in before["routing"]["overall"]["experts"])
    assert activations == previous + 8 * 2
    assert after["per_command"][body["ego"]["driving_command"]]["requests"] >= 1
    assert 0 < after["overall"]["normalized_entropy"] <= 1
    metrics = client.get("/metrics").text
    assert "artemis_expert_activations_total" in metrics
    assert 'artemis_stage_duration_seconds_count{stage="perception"}' in metrics


def mutate(body: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    body = json.loads(json.dumps(body))
    *parents, last = path.split(".")
    node = body
    for key in parents:
        node = node[key]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return body


BAD_BODIES = [
    ("ego.driving_command", "up", 422, "validation_error", "ego.driving_command"),
    ("ego.velocity", [1.0], 422, "validation_error", "ego.velocity"),
    ("cameras.cam_f0", "%%%notbase64", 422, "invalid_base64", "cameras.cam_f0"),
    (
        "cameras.cam_l0",
        base64.b64encode(b"GIF89a junk").decode(),
        422,
        "invalid_image",
        "cameras.cam_l0",
    ),
    ("cameras.cam_r0", KeyError, 422, "missing_camera", "cameras"),
    ("cameras.cam_b0", png_b64(), 422, "unknown_camera", "cameras"),
    ("cameras.cam_f0", png_b64((64, 36)), 422, "invalid_image", "cameras"),
    ("lidar.points", base64.b64encode(b"\0" * 10).decode(), 422, "invalid_lidar", "lidar.points"),
    ("lidar.num_fields", 2, 422, "validation_error", "lidar.num_fields"),
    ("options.samples", MAX_SAMPLES + 1, 422, "too_many_samples", "options.samples"),
    ("options.turbo", True, 422, "validation_error", "options.turbo"),
]


@pytest.mark.parametrize(("path", "value", "status", "code", "field"), BAD_BODIES)
def test_bad_body(
    client: TestClient, scene_dir: Path, path: str, value: Any, status: int, code: str, field: str
) -> None:
    response = client.post("/plan", json=mutate(plan_body(scene_dir), path, value))
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] == code and field in error["message"]
    assert error["request_id"] == response.headers["x-request-id"]


def test_bad_payload_classes(client: TestClient, scene_dir: Path) -> None:
    body = plan_body(scene_dir)
    text = json.dumps(body)
    cases = {
        "invalid_json": (text[:-5], 400),
        "validation_error": (
            json.dumps(mutate(body, "ego.velocity", [12345.5, 0.0])).replace("12345.5", "NaN"),
            422,
        ),
    }
    for code, (payload, status) in cases.items():
        response = client.post(
            "/plan", content=payload, headers={"content-type": "application/json"}
        )
        assert (response.status_code, response.json()["error"]["code"]) == (status, code)
    nan = client.post("/plan", content=cases["validation_error"][0]).json()["error"]
    assert "ego.velocity.0" in nan["message"] and "finite" in nan["message"]
    points = np.zeros((MAX_POINTS + 1, 3), dtype="<f4")
    many = mutate(
        body, "lidar", {"points": base64.b64encode(points.tobytes()).decode(), "num_fields": 3}
    )
    error = client.post("/plan", json=many).json()["error"]
    assert error["code"] == "too_many_points" and "lidar.points" in error["message"]
    nonfinite = np.full((10, 3), np.inf, dtype="<f4")
    bad = mutate(
        body, "lidar", {"points": base64.b64encode(nonfinite.tobytes()).decode(), "num_fields": 3}
    )
    assert "non-finite" in client.post("/plan", json=bad).json()["error"]["message"]
    big = client.post(
        "/plan", content=b" " * (MAX_BODY + 1), headers={"content-type": "application/json"}
    )
    assert (big.status_code, big.json()["error"]["code"]) == (413, "body_too_large")
    plain = client.post("/plan", content=text, headers={"content-type": "text/plain"})
    assert plain.status_code == 415
    assert client.get("/nowhere").json()["error"]["code"] == "not_found"
    assert client.post("/plan", json=body).status_code == 200


def test_docs_and_openapi(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    assert {"/plan", "/experts", "/healthz", "/readyz", "/metrics", "/model"} <= set(
        schema["paths"]
    )
    assert "PlanRequest" in schema["components"]["schemas"]
    assert client.get("/docs").status_code == 200
