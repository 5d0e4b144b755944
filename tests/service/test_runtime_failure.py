"""An onnxruntime failure mid-request is a 500 for that request only; the service keeps serving.

The bundle is ``fault_bundles.fragile_bundle``: its refinement graph only runs for a multiple
of 7 stacked runs, so a plain request (1 run) makes onnxruntime raise.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from fault_bundles import fragile_bundle
from oip_payloads import json_request, scene_tensors
from service_bundle import BundleFiles, plan_body, wait_ready

from artemis.service.app import create_app
from artemis.service.logging import LOGGER_NAME
from artemis.service.settings import ServiceSettings


@pytest.fixture(scope="module")
def client(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    bundle = fragile_bundle(bundle_files.bundle, tmp_path_factory.mktemp("fragile") / "bundle")
    with TestClient(
        create_app(
            ServiceSettings(bundle=bundle, threads=1, expert_parallelism=1, max_points=50_000)
        )
    ) as test_client:
        wait_ready(test_client)
        yield test_client


def test_runtime_failure_is_a_500_for_that_request_only(
    client: TestClient, scene_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.ERROR, logger=LOGGER_NAME):
        failed = client.post("/plan", json=plan_body(scene_dir), headers={"X-Request-ID": "boom"})
    assert failed.status_code == 500
    error = failed.json()["error"]
    assert error["code"] == "runtime_error" and error["request_id"] == "boom"
    assert "planning failed" in error["message"] and "boom" in error["message"]
    # onnxruntime's exception text is logged with the request id, never sent to the client.
    assert "Reshape" not in error["message"] and "Error" not in error["message"]
    logged = [r for r in caplog.records if getattr(r, "request_id", None) == "boom"]
    assert logged and logged[0].exc_info is not None and "Reshape" in caplog.text
    assert client.get("/healthz").status_code == 200
    ok = client.post("/plan", json=plan_body(scene_dir, proposals=True, samples=1, seed=0))
    assert ok.status_code == 200, ok.text
    assert client.post("/plan", json=plan_body(scene_dir)).status_code == 500
    metrics = client.get("/metrics").text
    assert 'artemis_http_requests_total{method="POST",route="/plan",status="500"} 2.0' in metrics


def test_runtime_failure_is_a_500_on_the_oip_route_too(client: TestClient, scene_dir: Path) -> None:
    """The same failure through ``/v2``: 500 in the protocol's form, the details in the log."""
    name = client.get("/model").json()["name"]
    response = client.post(
        f"/v2/models/{name}/infer",
        json=json_request(scene_tensors(scene_dir)),
        headers={"X-Request-ID": "boom-v2"},
    )
    assert response.status_code == 500
    assert list(response.json()) == ["error"]
    assert "planning failed" in response.json()["error"] and "boom-v2" in response.json()["error"]
    assert "Reshape" not in response.json()["error"]
