"""The OpenAPI document is as strict as the API (issue 32): written from the loaded bundle,
its encodings declared, and each operation's error statuses exactly those it can answer.

Each documented error status of each operation is provoked here (in-process, and 408 on a
real server, whose body deadline a test client cannot hold); that no undocumented status is
ever answered is what schemathesis' ``status_code_conformance`` checks over a real server's
document, in the run below, which also reports the share of 2xx answers and holds that
``/plan`` gets mostly valid requests (no "Schema validation mismatch" warning).
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from oip_payloads import json_request, scene_tensors
from service_bundle import CAMERAS, BundleFiles, plan_body, wait_ready

from artemis.service.app import create_app
from artemis.service.settings import ServiceSettings

TESTS = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(TESTS / "reliability"), str(TESTS / "e2e")]

from fuzz import FuzzPass, run_fuzz  # noqa: E402
from rawhttp import exchange, request_head  # noqa: E402
from service_server import serve_until_done  # noqa: E402

KEY = "exact-key"
MAX_BODY = 4 * 1024 * 1024
MAX_SAMPLES = 2
FUZZ_EXAMPLES = 25
# What each operation answers besides 200 (the handlers' and the middleware's, with a key).
EXPECTED_ERRORS = {
    ("get", "/healthz"): {413},
    ("get", "/readyz"): {413, 503},
    ("post", "/plan"): {400, 401, 408, 413, 415, 422, 500, 503},
    ("get", "/experts"): {401, 413, 500, 503},
    ("get", "/model"): {413, 500, 503},
    ("get", "/metrics"): {413, 500},
    ("get", "/v2"): {413},
    ("get", "/v2/health/live"): {413},
    ("get", "/v2/health/ready"): {413, 503},
    ("get", "/v2/models/{model_name}"): {404, 413, 503},
    ("get", "/v2/models/{model_name}/versions/{model_version}"): {404, 413, 503},
    ("get", "/v2/models/{model_name}/ready"): {404, 413, 503},
    ("get", "/v2/models/{model_name}/versions/{model_version}/ready"): {404, 413, 503},
    ("post", "/v2/models/{model_name}/infer"): {400, 401, 404, 408, 413, 415, 422, 500, 503},
    ("post", "/v2/models/{model_name}/versions/{model_version}/infer"): {
        400,
        401,
        404,
        408,
        413,
        415,
        422,
        500,
        503,
    },
}


def settings(bundle: Path) -> ServiceSettings:
    return ServiceSettings(
        bundle=bundle,
        threads=1,
        api_key=KEY,
        max_body_bytes=MAX_BODY,
        max_samples=MAX_SAMPLES,
        max_points=50_000,
    )


@pytest.fixture(scope="module")
def client(bundle_files: BundleFiles) -> Iterator[TestClient]:
    headers = {"Authorization": f"Bearer {KEY}"}
    app = create_app(settings(bundle_files.bundle))
    # A handler's failure is answered 500 by the app's handler instead of raised in the test.
    with TestClient(app, headers=headers, raise_server_exceptions=False) as test_client:
        wait_ready(test_client)
        yield test_client


@pytest.fixture(scope="module")
def doc(client: TestClient) -> dict[str, Any]:
    return client.get("/openapi.json").json()


@pytest.fixture(scope="module")
def model(client: TestClient) -> dict[str, str]:
    served = client.get("/model").json()
    return {"model_name": served["name"], "model_version": served["version"]}


def operations(doc: dict[str, Any]) -> dict[tuple[str, str], set[int]]:
    return {
        (method, path): {int(s) for s in op["responses"] if int(s) >= 400}
        for path, ops in doc["paths"].items()
        for method, op in ops.items()
    }


def test_every_operation_documents_exactly_its_errors(doc: dict[str, Any]) -> None:
    assert operations(doc) == EXPECTED_ERRORS
    for path, ops in doc["paths"].items():
        model = "OipError" if path.startswith("/v2") else "ErrorResponse"
        for op in ops.values():
            for status, response in op["responses"].items():
                if int(status) >= 400:
                    schema = response["content"]["application/json"]["schema"]
                    assert schema == {"$ref": f"#/components/schemas/{model}"}, (path, status)
    assert "HTTPValidationError" not in doc["components"]["schemas"]


def test_the_schema_is_the_loaded_bundles(doc: dict[str, Any], model: dict[str, str]) -> None:
    schemas = doc["components"]["schemas"]
    for name in ("PlanRequest", "PlanBinaryHeader"):
        cameras = schemas[name]["properties"]["cameras"]
        assert cameras["required"] == list(CAMERAS) and cameras["additionalProperties"] is False
    infer = schemas["OipInferRequest"]["properties"]
    names = [item["properties"]["name"]["const"] for item in infer["inputs"]["prefixItems"]]
    assert names == [*CAMERAS, "lidar", "velocity", "acceleration", "driving_command"]
    assert infer["inputs"]["items"] is False
    assert schemas["OipInferParameters"]["properties"]["samples"]["maximum"] == MAX_SAMPLES
    for path, ops in doc["paths"].items():
        for op in ops.values():
            for parameter in op.get("parameters", []):
                if parameter["in"] == "path":
                    assert parameter["schema"]["enum"] == [model[parameter["name"]]], path


def base64_fields(node: Any, where: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every schema whose description says it holds base64."""
    if isinstance(node, dict):
        if "base64" in str(node.get("description", "")).lower() and node.get("type") == "string":
            yield where, node
        for key, value in node.items():
            yield from base64_fields(value, f"{where}.{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from base64_fields(value, f"{where}[{i}]")


def test_encodings_are_declared(doc: dict[str, Any]) -> None:
    fields = dict(base64_fields(doc["components"]["schemas"]))
    assert len(fields) >= 4, list(fields)  # cameras, LiDAR points, the BEV PNG, OIP cameras
    for where, schema in fields.items():
        assert schema["contentEncoding"] == "base64", where
        assert "contentMediaType" in schema or "anyOf" in schema, where
    for path in ("/plan", "/v2/models/{model_name}/infer"):
        content = doc["paths"][path]["post"]["requestBody"]["content"]
        assert set(content) == {"application/json", "application/octet-stream"}, path
        binary = content["application/octet-stream"]["schema"]
        assert binary["contentMediaType"] == "application/octet-stream"
    answer = doc["paths"]["/v2/models/{model_name}/infer"]["post"]["responses"]["200"]["content"]
    assert set(answer) == {"application/json", "application/octet-stream"}


# How to provoke each status on an operation: (client, unstarted client, method, path, bodies)
# -> the answer. 503: the unstarted app (no lifespan) is not ready and has no bundle yet.
Provoke = Callable[[TestClient, TestClient, str, str, dict[str, Any]], httpx.Response]


def _send(client: TestClient, method: str, path: str, **kwargs: Any) -> httpx.Response:
    return client.request(method.upper(), path, **kwargs)


def _bad_body(method: str, path: str, bodies: dict[str, Any]) -> dict[str, Any]:
    return bodies["infer"] if "/infer" in path else bodies["plan"]


def _provoke_500(
    client: TestClient, path: str, method: str, bodies: dict[str, Any]
) -> httpx.Response:
    state = client.app.state.service
    failing = {
        "/experts": (state.diagnostics, "snapshot"),
        "/model": (state.runtime, "serving_info"),
    }
    failing["/metrics"] = (state.metrics, "render")
    target, name = failing.get(path, (state.planner, "run"))

    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("provoked")

    original = getattr(target, name)
    setattr(target, name, broken)
    try:
        body = _bad_body(method, path, bodies)["valid"] if method == "post" else None
        return _send(client, method, path, json=body)
    finally:
        setattr(target, name, original)


PROVOKE: dict[int, Provoke] = {
    400: lambda c, u, m, p, b: _send(
        c, m, p, content=b'{"x": ', headers={"content-type": "application/json"}
    ),
    401: lambda c, u, m, p, b: _send(c, m, p, headers={"Authorization": "Bearer wrong"}),
    404: lambda c, u, m, p, b: _send(c, m, p.replace("/models/" + b["name"], "/models/other")),
    413: lambda c, u, m, p, b: _send(c, m, p, headers={"content-length": str(MAX_BODY + 1)}),
    415: lambda c, u, m, p, b: _send(
        c, m, p, content=b"{}", headers={"content-type": "text/plain"}
    ),
    422: lambda c, u, m, p, b: _send(c, m, p, json=_bad_body(m, p, b)["invalid"]),
    500: lambda c, u, m, p, b: _provoke_500(c, p, m, b),
    503: lambda c, u, m, p, b: _send(u, m, p, headers={"Authorization": f"Bearer {KEY}"}),
}


@pytest.fixture(scope="module")
def bodies(client: TestClient, model: dict[str, str], scene_dir: Path) -> dict[str, Any]:
    tensors = scene_tensors(scene_dir)
    valid = json_request(tensors)
    invalid = json_request({**tensors, "velocity": [500.0, 0.0]})
    plan = plan_body(scene_dir)
    return {
        "name": model["model_name"],
        "plan": {
            "valid": plan,
            "invalid": {**plan, "ego": {**plan["ego"], "velocity": [500.0, 0.0]}},
        },
        "infer": {"valid": valid, "invalid": invalid},
    }


@pytest.mark.parametrize(("method", "path"), sorted(EXPECTED_ERRORS))
def test_each_documented_error_is_answered(
    client: TestClient,
    bundle_files: BundleFiles,
    model: dict[str, str],
    bodies: dict[str, Any],
    method: str,
    path: str,
) -> None:
    unstarted = TestClient(create_app(settings(bundle_files.bundle)))  # no lifespan: not ready
    concrete = path.format(**model)
    for status in sorted(EXPECTED_ERRORS[(method, path)] - {408}):
        response = PROVOKE[status](client, unstarted, method, concrete, bodies)
        assert response.status_code == status, (status, response.text)
        body = response.json()
        assert list(body) == ["error"]
        assert isinstance(body["error"], str if path.startswith("/v2") else dict)


@pytest.fixture(scope="module")
def server(bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    yield from serve_until_done(
        bundle_files.bundle,
        tmp_path_factory.mktemp("logs") / "server.log",
        ARTEMIS_MAX_SAMPLES=str(MAX_SAMPLES),
        ARTEMIS_READ_TIMEOUT_S="1",
    )


@pytest.mark.parametrize("path", ["/plan", "/v2/models/{model_name}/infer"])
def test_a_stalled_body_is_408(server: Any, path: str) -> None:
    name = server.get("/model").json()["name"]
    head = request_head(
        "POST", path.format(model_name=name), {"Content-Type": "application/json"}, 100
    )
    response = exchange(server.port, [head + b'{"inputs": '], timeout_s=20)
    assert response is not None and response.status == 408
    body = json.loads(response.body)
    assert isinstance(body["error"], str if path.startswith("/v2") else dict)


def interactions(report_dir: Path) -> Iterator[tuple[str, str, str, int]]:
    """(operation, generation mode, request method, status) of every recorded call."""
    for report in sorted(report_dir.rglob("*.ndjson")):
        for line in report.read_text().splitlines():
            finished = json.loads(line).get("ScenarioFinished")
            if not finished:
                continue
            recorder = finished["recorder"]
            for case_id, interaction in recorder.get("interactions", {}).items():
                response = interaction.get("response")
                if response is None:
                    continue
                case = recorder["cases"].get(case_id, {}).get("value", {})
                mode = case.get("meta", {}).get("generation", {}).get("mode", "unknown")
                method = interaction["request"]["method"].lower()
                yield recorder["label"], mode, method, int(response["status_code"])


def test_schemathesis_finds_the_document_exact(server: Any, tmp_path: Path) -> None:
    """``--checks all`` over every operation: no failed check, no undocumented status, no
    schema-mismatch warning, and the share of 2xx answers per operation (printed)."""
    result = run_fuzz(server.url, [FuzzPass(FUZZ_EXAMPLES)], tmp_path / "report", seed=32)
    assert result["exit_codes"] == [0], result["output_tail"]
    assert not result["failed_checks"], result["failures"]
    assert "Schema validation mismatch" not in result["output_tail"]
    assert "mostly rejected generated data" not in result["output_tail"]
    documented = operations(server.get("/openapi.json").json())
    by_operation: dict[str, Counter[str]] = {}
    for label, mode, method, status in interactions(tmp_path / "report"):
        operation_method, _, path = label.partition(" ")
        if label.startswith("GET ") or label.startswith("POST "):
            op = (operation_method.lower(), path)
            if method == op[0] and status >= 400:
                assert status in documented[op], (label, mode, status)
            by_operation.setdefault(label, Counter())[f"{mode} {status // 100}xx"] += 1
    lines = []
    for label, counts in sorted(by_operation.items()):
        total = sum(counts.values())
        ok = sum(n for key, n in counts.items() if key.endswith(" 2xx"))
        positive = sum(n for key, n in counts.items() if key.startswith("positive"))
        positive_ok = counts.get("positive 2xx", 0)
        lines.append(
            f"{label}: {ok}/{total} answered 2xx ({ok / total:.0%}); "
            f"schema-valid {positive_ok}/{positive} 2xx"
        )
        assert positive_ok == positive > 0, (label, counts)  # every valid request plans
    total = sum(result["statuses"].values())
    print(
        "\nschemathesis --checks all, answers 2xx per operation:\n" + "\n".join(lines),
        f"\nall {total} generated requests: {result['share_200']:.0%} 2xx, {result['statuses']}",
    )
    plan = by_operation["POST /plan"]
    assert plan["positive 2xx"] >= plan["negative 4xx"] / 10, plan
