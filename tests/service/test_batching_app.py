"""Micro-batching on the real runtime: concurrent requests share a call and get the same plans."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from service_bundle import BundleFiles, plan_body, poses, wait_ready

from artemis.service.app import create_app
from artemis.service.settings import ServiceSettings

CLIENTS = 4


def ready(client: TestClient) -> TestClient:
    wait_ready(client)
    return client


def test_batched_plans_equal_unbatched(bundle_files: BundleFiles, scene_dir: Path) -> None:
    body = plan_body(scene_dir, proposals=True)
    common = {"bundle": bundle_files.bundle, "threads": 1, "max_points": 50_000}
    with TestClient(create_app(ServiceSettings(**common))) as plain:
        reference = ready(plain).post("/plan", json=body).json()
    settings = ServiceSettings(**common, batch_max=CLIENTS, batch_wait_ms=200.0, queue_size=CLIENTS)
    with TestClient(create_app(settings)) as batched:
        ready(batched)
        answers: list[dict] = []

        def call() -> None:
            answers.append(batched.post("/plan", json=body).json())

        threads = [threading.Thread(target=call) for _ in range(CLIENTS)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
        metrics = batched.get("/metrics").text
    assert len(answers) == CLIENTS
    for answer in answers:
        np.testing.assert_allclose(
            poses(answer["trajectory"]), poses(reference["trajectory"]), atol=1e-5
        )
        for got, want in zip(answer["proposals"], reference["proposals"]):
            np.testing.assert_allclose(
                poses(got["trajectory"]), poses(want["trajectory"]), atol=1e-5
            )
    calls = float(re.search(r"artemis_batch_size_count (\S+)", metrics).group(1))
    assert calls < CLIENTS, f"{CLIENTS} concurrent requests took {calls} runtime calls"
