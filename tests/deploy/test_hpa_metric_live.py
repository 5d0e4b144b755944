"""The gauges the HPA scales on (through the Prometheus adapter's rule) are on a real server's
/metrics, and count the requests in the pod: at most ``workers`` planning, the rest waiting."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator

import pytest
from deploy_manifests import ROOT, adapter_rules
from prometheus_client.parser import text_string_to_metric_families

from artemis_client import ArtemisClient, request_from_folder

sys.path.insert(0, str(ROOT / "tests" / "e2e"))

from service_server import ServerProcess, serve_until_done

CLIENTS = 4
PLANS_PER_CLIENT = 3
POLL_S = 0.005
DEADLINE_S = 60.0
GAUGES = ("artemis_in_flight", "artemis_queue_depth")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    log = tmp_path_factory.mktemp("hpa-metric") / "server.log"
    yield from serve_until_done(ROOT / "bundles" / "artemis-demo", log, ARTEMIS_WORKERS="1")


def gauges(server: ServerProcess) -> dict[str, tuple[str, float]]:
    """Name → (type, value) of the unlabelled families on /metrics."""
    text = server.get("/metrics").text
    return {
        family.name: (family.type, family.samples[0].value)
        for family in text_string_to_metric_families(text)
        if family.samples and not family.samples[0].labels
    }


def test_the_adapter_gauges_are_exported_and_idle_at_rest(server: ServerProcess) -> None:
    (rule,) = adapter_rules()[0]
    found = gauges(server)
    for name in GAUGES:
        assert name in rule["metricsQuery"]
        assert found[name] == ("gauge", 0.0), (name, found.get(name))


def test_they_count_the_requests_in_the_pod_under_load(server: ServerProcess) -> None:
    request = request_from_folder(ROOT / "examples" / "scene").build()
    errors: list[BaseException] = []

    def client() -> None:
        try:
            with ArtemisClient(server.url, timeout_s=30) as sdk:
                for _ in range(PLANS_PER_CLIENT):
                    sdk.plan(request)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=client) for _ in range(CLIENTS)]
    for thread in threads:
        thread.start()
    seen: list[tuple[float, float]] = []
    deadline = time.monotonic() + DEADLINE_S
    while any(t.is_alive() for t in threads) and time.monotonic() < deadline:
        found = gauges(server)
        seen.append(tuple(found[name][1] for name in GAUGES))
        time.sleep(POLL_S)
    for thread in threads:
        thread.join(DEADLINE_S)
    assert not errors, errors
    assert max(in_flight for in_flight, _ in seen) <= 1, "one planning run (ARTEMIS_WORKERS=1)"
    # What the adapter's metricsQuery sums: planning + waiting.
    assert max(in_flight + waiting for in_flight, waiting in seen) >= 2, seen
    assert tuple(gauges(server)[name][1] for name in GAUGES) == (0.0, 0.0)
