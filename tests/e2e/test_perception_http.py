"""``options.perception`` over HTTP on a real ``artemis serve``: the answer carries exactly what
the offline runtime perceived, only when asked, and the OpenAPI document describes it."""

from __future__ import annotations

import base64
import io
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image
from service_bundle import BundleFiles, offline_plan, plan_body, poses
from service_server import ServerProcess


@pytest.fixture(scope="module")
def server(
    bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    process = ServerProcess(bundle_files.bundle, tmp_path_factory.mktemp("logs") / "server.log")
    try:
        process.wait_ready()
        yield process
    finally:
        process.stop()


def plan(server: ServerProcess, **options) -> dict:
    response = httpx.post(server.url + "/plan", json=plan_body(**options), timeout=60.0)
    assert response.status_code == 200, response.text
    return response.json()


def test_perception_is_what_the_runtime_saw(
    server: ServerProcess, bundle_files: BundleFiles, scene_dir: Path
) -> None:
    answer = plan(server, folder=scene_dir, perception=True, proposals=True)
    offline, _ = offline_plan(bundle_files.bundle, scene_dir, proposals=True)
    np.testing.assert_allclose(poses(answer["trajectory"]), offline.trajectory[0], atol=1e-6)

    sem = answer["perception"]["bev_semantic"]
    logits = offline.perception["bev_semantic"][0]
    with Image.open(io.BytesIO(base64.b64decode(sem["png"]))) as image:
        classes = np.asarray(image)
    np.testing.assert_array_equal(classes, np.argmax(logits, axis=0)[::-1, ::-1])
    assert (sem["height"], sem["width"]) == logits.shape[1:]
    assert sem["classes"][0] == "background" and len(sem["classes"]) == logits.shape[0]

    agents = answer["perception"]["agents"]
    scores = 1.0 / (1.0 + np.exp(-offline.perception["agent_logits"][0].astype(np.float64)))
    order = np.argsort(-scores, kind="stable")
    assert len(agents) == len(order)
    got = np.array([[a[k] for k in ("x", "y", "heading", "length", "width")] for a in agents])
    # Rounded to 1 mm and 1e-4 rad / score in the answer.
    np.testing.assert_allclose(got, offline.perception["agent_states"][0][order], atol=6e-4)
    np.testing.assert_allclose([a["score"] for a in agents], scores[order], atol=6e-5)


def test_perception_only_when_asked(server: ServerProcess, scene_dir: Path) -> None:
    assert plan(server, folder=scene_dir).get("perception") is None
    with_it = plan(server, folder=scene_dir, perception=True)
    without = plan(server, folder=scene_dir, perception=False)
    assert with_it["trajectory"] == without["trajectory"], "the option must not change the plan"


def test_openapi_documents_the_option(server: ServerProcess) -> None:
    spec = server.get("/openapi.json").json()["components"]["schemas"]
    option = spec["OptionsIn"]["properties"]["perception"]
    assert option["default"] is False and "semantic map" in option["description"]
    assert "PerceptionOut" in str(spec["PlanResponse"]["properties"]["perception"])
    assert "class index" in spec["BevSemanticOut"]["properties"]["png"]["description"]
    assert "score" in spec["AgentOut"]["properties"]
