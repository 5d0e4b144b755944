"""The Open Inference Protocol v2 routes in-process (real bundle, real onnxruntime): metadata,
the same plan as ``POST /plan`` in both encodings, and the same limits, auth, admission,
metrics and error statuses, with the protocol's ``{"error": message}`` under ``/v2`` only.

The official clients (tritonclient, KServe's SDK) run against a real server in
tests/e2e/test_oip_http.py.
"""

from __future__ import annotations

import base64
import copy
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hostile_payloads import png_claiming
from oip_payloads import (
    HEADER_LENGTH,
    binary_request,
    json_request,
    native_arrays,
    outputs_of,
    scene_tensors,
)
from service_bundle import CAMERAS, BundleFiles, binary_body, plan_body, wait_ready

from artemis.service.app import create_app
from artemis.service.settings import ServiceSettings

MAX_POINTS = 50_000
MAX_BODY = 4 * 1024 * 1024
MAX_SAMPLES = 3
KEY = "oip-key"
AUTH = {"Authorization": f"Bearer {KEY}"}


@pytest.fixture(scope="module")
def client(bundle_files: BundleFiles) -> Iterator[TestClient]:
    settings = ServiceSettings(
        bundle=bundle_files.bundle,
        threads=1,
        max_points=MAX_POINTS,
        max_body_bytes=MAX_BODY,
        max_samples=MAX_SAMPLES,
        workers=1,
        queue_size=2,
        api_key=KEY,
    )
    with TestClient(create_app(settings), headers=AUTH) as test_client:
        wait_ready(test_client)
        yield test_client


@pytest.fixture(scope="module")
def model(client: TestClient) -> dict[str, Any]:
    return client.get("/model").json()


@pytest.fixture(scope="module")
def tensors(scene_dir: Path) -> dict[str, Any]:
    return scene_tensors(scene_dir)


def infer_path(model: dict[str, Any], version: bool = False) -> str:
    path = f"/v2/models/{model['name']}"
    return (path + f"/versions/{model['version']}" if version else path) + "/infer"


def test_server_metadata_and_health(client: TestClient) -> None:
    server = client.get("/v2").json()
    assert server["name"] == "artemis" and "binary_tensor_data" in server["extensions"]
    assert server["version"] == "0.1.0"
    assert client.get("/v2/health/live").json() == {"live": True}
    assert client.get("/v2/health/ready").json() == {"ready": True}


def test_model_metadata_is_the_bundles(client: TestClient, model: dict[str, Any]) -> None:
    name, version = model["name"], model["version"]
    meta = client.get(f"/v2/models/{name}").json()
    assert client.get(f"/v2/models/{name}/versions/{version}").json() == meta
    assert (meta["name"], meta["versions"]) == (name, [version])
    inputs = {t["name"]: (t["datatype"], t["shape"]) for t in meta["inputs"]}
    assert inputs == {
        **dict.fromkeys(CAMERAS, ("BYTES", [1])),
        "lidar": ("FP32", [-1, -1]),
        "velocity": ("FP32", [2]),
        "acceleration": ("FP32", [2]),
        "driving_command": ("BYTES", [1]),
    }
    outputs = {t["name"]: (t["datatype"], t["shape"]) for t in meta["outputs"]}
    steps, experts = model["trajectory"]["num_poses"], model["experts"]["num_private"]
    top_k = model["experts"]["top_k"]
    assert outputs["trajectory"] == outputs["uncertainty"] == ("FP32", [steps, 3])
    assert outputs["router_weights"] == ("FP32", [steps, experts]) == ("FP32", [8, 5])
    assert outputs["top_k"] == ("INT64", [steps, top_k])
    assert outputs["top_k_experts"] == ("BYTES", [steps, top_k])
    assert outputs["proposals"] == ("FP32", [experts, steps, 3])
    assert outputs["samples"] == ("FP32", [-1, steps, 3])
    assert client.get(f"/v2/models/{name}/ready").json() == {"name": name, "ready": True}
    assert client.get(f"/v2/models/{name}/versions/{version}/ready").status_code == 200


@pytest.mark.parametrize(
    "path",
    [
        "/v2/models/other",
        "/v2/models/other/ready",
        "/v2/models/{name}/versions/9.9/ready",
        "/v2/models/{name}/versions/9.9",
        "/v2/models/other/infer",
    ],
)
def test_unknown_models_are_404_in_the_protocols_form(
    client: TestClient, model: dict[str, Any], path: str
) -> None:
    path = path.format(name=model["name"])
    response = client.post(path, json={}) if path.endswith("infer") else client.get(path)
    assert response.status_code == 404
    assert list(response.json()) == ["error"] and model["name"] in response.json()["error"]


def test_infer_plans_what_plan_plans(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any], scene_dir: Path
) -> None:
    """The same request through /plan and /v2 (JSON form): the same plan, to the bit."""
    options = {"proposals": True, "samples": 2, "seed": 7, "perception": True}
    native = client.post("/plan", json=plan_body(scene_dir, **options))
    assert native.status_code == 200, native.text
    response = client.post(infer_path(model), json={**json_request(tensors, options), "id": "r1"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/json"
    head = response.json()
    assert (head["model_name"], head["model_version"], head["id"]) == (
        model["name"],
        model["version"],
        "r1",
    )
    assert head["parameters"]["request_id"] == response.headers["x-request-id"]
    got, want = outputs_of(response), native_arrays(native.json())
    assert (
        set(got)
        == set(want)
        == {
            "trajectory",
            "initial_trajectory",
            "uncertainty",
            "router_weights",
            "top_k",
            "top_k_experts",
            "proposals",
            "samples",
            "bev_semantic",
            "agents",
        }
    )
    for name, values in want.items():
        assert got[name].dtype == values.dtype or values.dtype == object, name
        np.testing.assert_array_equal(got[name], values, err_msg=name)
    assert got["trajectory"].shape == (8, 3) and got["router_weights"].shape == (8, 5)
    assert got["proposals"].shape == (5, 8, 3) and got["samples"].shape == (2, 8, 3)
    meta = {
        t["name"]: t["shape"] for t in client.get(f"/v2/models/{model['name']}").json()["outputs"]
    }
    assert list(got["bev_semantic"].shape) == meta["bev_semantic"]
    assert list(got["agents"].shape) == meta["agents"]


def test_binary_extension_plans_the_same(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any], scene_dir: Path
) -> None:
    """Binary inputs (BYTES length-prefixed) beside JSON ones; binary and JSON outputs."""
    native = native_arrays(client.post("/plan", json=plan_body(scene_dir, proposals=True)).json())
    outputs = [
        {"name": "proposals", "parameters": {"binary_data": True}},
        {"name": "top_k_experts", "parameters": {"binary_data": True}},
        {"name": "trajectory"},
        {"name": "top_k", "parameters": {"binary_data": False}},
    ]
    body, headers = binary_request(
        tensors, {"proposals": True, "binary_data_output": True}, outputs, ("velocity",)
    )
    response = client.post(infer_path(model, version=True), content=body, headers=headers)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/octet-stream"
    length = int(response.headers[HEADER_LENGTH])
    head = json.loads(response.content[:length])
    assert [o["name"] for o in head["outputs"]] == [o["name"] for o in outputs]
    binary = {o["name"] for o in head["outputs"] if "binary_data_size" in o.get("parameters", {})}
    assert binary == {"proposals", "top_k_experts", "trajectory"}
    got = outputs_of(response)
    for name in ("proposals", "top_k_experts", "trajectory", "top_k"):
        np.testing.assert_array_equal(got[name], native[name], err_msg=name)
    plain, _ = binary_request(tensors)
    json_only = client.post(infer_path(model), content=plain, headers=headers)
    assert json_only.status_code == 400  # the header length no longer fits the body
    assert json_only.json()["error"].startswith("body: ")


def changed(request: dict[str, Any], name: str, **fields: Any) -> dict[str, Any]:
    request = copy.deepcopy(request)
    for tensor in request["inputs"]:
        if tensor["name"] == name:
            tensor.update(fields)
    return request


def without(request: dict[str, Any], name: str) -> dict[str, Any]:
    request = copy.deepcopy(request)
    request["inputs"] = [t for t in request["inputs"] if t["name"] != name]
    return request


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


POINTS_OVER = np.zeros((MAX_POINTS + 1, 3), dtype="<f4")
INF_POINTS = np.full((4, 3), np.inf, dtype="<f4")
# The same fault through /plan (a change of its JSON body) and /v2 (of the JSON request):
# both answer the same status.
Native = Callable[[dict[str, Any]], dict[str, Any]]
Oip = Callable[[dict[str, Any]], dict[str, Any]]
SAME_FAULTS: list[tuple[str, Native, Oip, int, str]] = [
    (
        "camera_not_an_image",
        lambda b: {**b, "cameras": {**b["cameras"], "cam_l0": b64(b"GIF89a junk")}},
        lambda r: changed(r, "cam_l0", data=[b64(b"GIF89a junk")]),
        422,
        "cameras.cam_l0",
    ),
    (
        "camera_not_base64",
        lambda b: {**b, "cameras": {**b["cameras"], "cam_f0": "%%%"}},
        lambda r: changed(r, "cam_f0", data=["%%%"]),
        422,
        "cameras.cam_f0",
    ),
    (
        "decompression_bomb",
        lambda b: {**b, "cameras": {**b["cameras"], "cam_r0": b64(png_claiming(20000, 20000))}},
        lambda r: changed(r, "cam_r0", data=[b64(png_claiming(20000, 20000))]),
        422,
        "cameras.cam_r0",
    ),
    (
        "missing_camera",
        lambda b: {**b, "cameras": {k: v for k, v in b["cameras"].items() if k != "cam_r0"}},
        lambda r: without(r, "cam_r0"),
        422,
        "inputs: missing ['cam_r0']",
    ),
    (
        "unknown_camera",
        lambda b: {**b, "cameras": {**b["cameras"], "cam_b0": b["cameras"]["cam_f0"]}},
        lambda r: {**r, "inputs": [*r["inputs"], {**r["inputs"][0], "name": "cam_b0"}]},
        422,
        "inputs: unknown ['cam_b0']",
    ),
    (
        "too_few_lidar_fields",
        lambda b: {
            **b,
            "lidar": {"points": b64(np.zeros((4, 2), "<f4").tobytes()), "num_fields": 2},
        },
        lambda r: changed(r, "lidar", shape=[4, 2], data=[0.0] * 8),
        422,
        "lidar",
    ),
    (
        "too_many_points",
        lambda b: {**b, "lidar": {"points": b64(POINTS_OVER.tobytes()), "num_fields": 3}},
        lambda r: changed(r, "lidar", shape=[MAX_POINTS + 1, 3], data=POINTS_OVER.ravel().tolist()),
        422,
        "lidar",
    ),
    (
        "non_finite_points",
        lambda b: {**b, "lidar": {"points": b64(INF_POINTS.tobytes()), "num_fields": 3}},
        lambda r: changed(r, "lidar", shape=[4, 3], data=[1e39] * 12),
        422,
        "non-finite",
    ),
    (
        "velocity_out_of_bounds",
        lambda b: {**b, "ego": {**b["ego"], "velocity": [100.5, 0.0]}},
        lambda r: changed(r, "velocity", data=[100.5, 0.0]),
        422,
        "velocity.0",
    ),
    (
        "unknown_driving_command",
        lambda b: {**b, "ego": {**b["ego"], "driving_command": "up"}},
        lambda r: changed(r, "driving_command", data=["up"]),
        422,
        "driving_command",
    ),
    (
        "too_many_samples",
        lambda b: {**b, "options": {"samples": MAX_SAMPLES + 1}},
        lambda r: {**r, "parameters": {"samples": MAX_SAMPLES + 1}},
        422,
        "samples",
    ),
    (
        "unknown_option",
        lambda b: {**b, "options": {"turbo": True}},
        lambda r: {**r, "parameters": {"turbo": True}},
        422,
        "parameters.turbo",
    ),
    (
        "integer_written_as_float",
        lambda b: {**b, "options": {"samples": 1.0}},
        lambda r: {**r, "parameters": {"samples": 1.0}},
        422,
        "parameters.samples",
    ),
]


@pytest.mark.parametrize(
    ("native", "oip", "status", "says"),
    [case[1:] for case in SAME_FAULTS],
    ids=[case[0] for case in SAME_FAULTS],
)
def test_the_same_fault_gets_the_same_status(
    client: TestClient,
    model: dict[str, Any],
    tensors: dict[str, Any],
    scene_dir: Path,
    native: Native,
    oip: Oip,
    status: int,
    says: str,
) -> None:
    plan = client.post("/plan", json=native(plan_body(scene_dir)))
    infer = client.post(infer_path(model), json=oip(json_request(tensors)))
    assert plan.status_code == infer.status_code == status, (plan.text, infer.text)
    assert list(infer.json()) == ["error"] and says in infer.json()["error"], infer.text
    assert plan.json()["error"]["code"]  # the native envelope is unchanged


def test_framing_limits_and_media_types_match_plan(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any], scene_dir: Path
) -> None:
    path = infer_path(model)
    json_headers = {"content-type": "application/json"}
    for body, status in (
        (b'{"inputs": ', 400),
        (b'{"a": 1, "a": 2}', 400),
        (b" " * (MAX_BODY + 1), 413),
    ):
        plan = client.post("/plan", content=body, headers=json_headers)
        infer = client.post(path, content=body, headers=json_headers)
        assert plan.status_code == infer.status_code == status, infer.text
        assert list(infer.json()) == ["error"]
    text = {"content-type": "text/plain"}
    assert client.post("/plan", content=b"{}", headers=text).status_code == 415
    assert client.post(path, content=b"{}", headers=text).status_code == 415
    raw, headers = binary_request(tensors)
    native, native_headers = binary_body(plan_body(scene_dir))
    for bad in (raw[:-1], raw + b"x"):
        assert client.post(path, content=bad, headers=headers).status_code == 400
    assert client.post("/plan", content=native[:-1], headers=native_headers).status_code == 400
    octet = {"content-type": "application/octet-stream"}
    assert client.post(path, content=raw, headers=octet).status_code == 400
    assert client.post("/plan", content=native, headers=octet).status_code == 400


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda r: changed(r, "lidar", datatype="FP64"), "lidar: datatype 'FP64', expected FP32"),
        (lambda r: changed(r, "velocity", shape=[1, 2]), "velocity: shape [1, 2], expected [2]"),
        (lambda r: changed(r, "cam_f0", shape=[2], data=["AAAA", "AAAA"]), "cam_f0: shape [2]"),
        (lambda r: changed(r, "velocity", data=[1.0, True]), "FP32 data must be JSON numbers"),
        (lambda r: changed(r, "velocity", data=[[1.0], [2.0]]), "nested deeper than shape [2]"),
        (lambda r: changed(r, "velocity", data=[1.0, 2.0, 3.0]), "data holds 3 top-level"),
        (
            lambda r: changed(r, "lidar", shape=[3, 6], data=[[0.0] * 5] * 3),
            "nested otherwise than shape [3, 6]",
        ),
        (lambda r: changed(r, "driving_command", data=[1]), "BYTES data must be strings"),
        (lambda r: changed(r, "lidar", data=None), "lidar: has no data"),
        (lambda r: changed(r, "lidar", shape=[0, 3], data=[]), "lidar: shape [0, 3]: no points"),
        (
            lambda r: changed(r, "velocity", parameters={"binary_data_size": 0}),
            "has both data and parameters.binary_data_size",
        ),
        (lambda r: changed(r, "velocity", parameters={"x": 1}), "velocity.parameters: unknown"),
        (lambda r: {**r, "inputs": [*r["inputs"], r["inputs"][0]]}, "given more than once"),
        (lambda r: {**r, "outputs": [{"name": "nope"}]}, "outputs.0.name: unknown output"),
        (lambda r: {**r, "outputs": [{"name": "proposals"}]}, "needs the parameter 'proposals'"),
        (
            lambda r: {**r, "outputs": [{"name": "top_k"}, {"name": "top_k"}]},
            "asked more than once",
        ),
        (
            lambda r: {**r, "outputs": [{"name": "top_k", "parameters": {"classification": 2}}]},
            "outputs.0.parameters: unknown ['classification']",
        ),
        (lambda r: {**r, "model_name": "other"}, "model_name: 'other'"),
        (lambda r: {**r, "extra": 1}, "extra: Extra inputs are not permitted"),
        (lambda r: {**r, "parameters": {"binary_data_output": 1}}, "must be a boolean"),
        (lambda r: {**r, "parameters": {"seed": None}}, "parameters.seed"),
    ],
)
def test_tensor_errors_are_422_naming_the_field(
    client: TestClient,
    model: dict[str, Any],
    tensors: dict[str, Any],
    change: Callable[[dict[str, Any]], dict[str, Any]],
    says: str,
) -> None:
    response = client.post(infer_path(model), json=change(json_request(tensors)))
    assert response.status_code == 422, response.text
    assert list(response.json()) == ["error"] and says in response.json()["error"]


def test_binary_tensor_errors(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any]
) -> None:
    path = infer_path(model)
    body, headers = binary_request({**tensors, "cam_l0": b""})
    ok = client.post(path, content=body, headers=headers)
    assert ok.status_code == 422 and ok.json()["error"].startswith("cameras.cam_l0")
    length = int(headers[HEADER_LENGTH])
    head = json.loads(body[:length])
    for tensor in head["inputs"]:
        if tensor["name"] == "velocity":
            tensor["shape"] = [3]
    bad_head = json.dumps(head).encode()
    short = client.post(
        path, content=bad_head + body[length:], headers={HEADER_LENGTH: str(len(bad_head))}
    )
    assert short.status_code == 422
    assert "velocity: shape [3], expected [2]" in short.json()["error"]
    command = {**tensors, "driving_command": b"\xff\xfe"}
    body, headers = binary_request(command)
    assert "not UTF-8" in client.post(path, content=body, headers=headers).json()["error"]


def test_api_key_guards_infer_only(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any]
) -> None:
    anonymous = {"Authorization": ""}
    denied = client.post(infer_path(model), json=json_request(tensors), headers=anonymous)
    assert denied.status_code == 401 and list(denied.json()) == ["error"]
    assert denied.headers["www-authenticate"] == "Bearer"
    assert client.post("/plan", json={}, headers=anonymous).status_code == 401
    versioned = client.post(infer_path(model, True), json={}, headers=anonymous)
    assert versioned.status_code == 401
    for path in ("/v2", "/v2/health/ready", f"/v2/models/{model['name']}"):
        assert client.get(path, headers=anonymous).status_code == 200, path


def test_overload_is_503_and_counted(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any]
) -> None:
    admission = client.app.state.service.admission
    slots = [admission.reserve() for _ in range(admission.capacity)]
    try:
        refused = client.post(infer_path(model), json=json_request(tensors))
        plan = client.post("/plan", json={})
    finally:
        for slot in slots:
            slot.release()
    assert refused.status_code == plan.status_code == 503
    assert refused.headers["retry-after"] == plan.headers["retry-after"]
    assert list(refused.json()) == ["error"] and "capacity" in refused.json()["error"]
    assert plan.json()["error"]["code"] == "overloaded"
    metrics = client.get("/metrics").text
    assert 'artemis_rejected_total{reason="overloaded"} 2.0' in metrics
    route = '{method="POST",route="/v2/models/{model_name}/infer",status="503"}'
    assert f"artemis_http_requests_total{route} 1.0" in metrics
    assert client.post(infer_path(model), json=json_request(tensors)).status_code == 200


def test_infer_is_measured_as_plan_is(
    client: TestClient, model: dict[str, Any], tensors: dict[str, Any]
) -> None:
    def count(text: str, series: str) -> float:
        lines = [line for line in text.splitlines() if line.startswith(series + " ")]
        return float(lines[0].split()[-1]) if lines else 0.0

    stage = 'artemis_stage_duration_seconds_count{stage="perception"}'
    before = client.get("/metrics").text
    assert client.post(infer_path(model), json=json_request(tensors)).status_code == 200
    after = client.get("/metrics").text
    assert count(after, stage) == count(before, stage) + 1
    route = 'artemis_http_requests_total{method="POST",route="/v2/models/{model_name}/infer",status="200"}'
    assert count(after, route) == count(before, route) + 1
    assert client.get("/experts").json()["routing"]["requests"] >= 1


def test_before_ready_the_routes_say_503(bundle_files: BundleFiles, model: dict[str, Any]) -> None:
    """Without start-up (no lifespan): the protocol's readiness and inference are 503."""
    app = create_app(ServiceSettings(bundle=bundle_files.bundle))
    client = TestClient(app)  # not entered: the lifespan never starts
    name = model["name"]
    for method, path in (
        ("get", "/v2/health/ready"),
        ("get", f"/v2/models/{name}"),
        ("get", f"/v2/models/{name}/ready"),
        ("post", f"/v2/models/{name}/infer"),
    ):
        response = getattr(client, method)(path)
        assert response.status_code == 503, path
        assert list(response.json()) == ["error"] and "retry-after" in response.headers
    assert client.get("/v2/health/live").status_code == 200
    assert client.get("/readyz").json()["error"]["code"] == "not_ready"
