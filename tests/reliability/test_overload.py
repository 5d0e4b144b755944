"""Overload (CI length): 4× the sustainable /plan rate, open loop, against a real server.

Every answer is 200 or 503 with ``Retry-After``, the 503s come fast (admission is decided
from the headers, before the body is parsed) and ``/healthz`` and ``/experts`` stay fast
meanwhile. The goal of issue 13 is p99 ≤ 50 ms for all three. Client, server and neighbours
share 2 cores here, so this test holds the client-observed median to that goal (before issue 13
the 503 median alone was 370 ms), the server's own p99 (its access log: ASGI call to last byte)
to ``SERVER_P99_MS`` and the client-observed p99 to ``CLIENT_P99_MS``, a bound for stalls; the
committed run (``bench/reliability.py overload``) reports the real tail.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from load import overload, server_side, service_time
from service_bundle import BundleFiles, plan_body
from service_server import serve_until_done

MULTIPLE = 4.0
DURATION_S = 12.0
GOAL_MS = 50.0
SERVER_P99_MS = 100.0
CLIENT_P99_MS = 1000.0

# Latency bounds under load: `make test` runs this alone on the cores.
pytestmark = pytest.mark.exclusive


def test_overload_is_refused_fast(
    bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path
) -> None:
    body = json.dumps(plan_body(scene_dir, proposals=True)).encode()
    log = tmp_path / "server.log"
    for server in serve_until_done(bundle_files.bundle, log, ARTEMIS_QUEUE_SIZE="2"):
        rate = 1.0 / service_time(server.url, body, runs=5)
        result = overload(server.url, body, rate, MULTIPLE, DURATION_S)
        assert result["errors"] == 0, result["error_examples"]
        assert result["statuses"].get("200", 0) > 0 and result["statuses"].get("503", 0) > 0
        assert result["missing_retry_after"] == 0
        for timing in (result["refused_503"], *result["probes"].values()):
            assert timing["n"] > 10, result
            assert timing["p50_ms"] <= GOAL_MS and timing["p99_ms"] <= CLIENT_P99_MS, result
        for path, status in (("/plan", 503), ("/experts", 200)):  # /healthz is not logged
            own = server_side(log, path, status)
            assert own["n"] > 10 and own["p99_ms"] <= SERVER_P99_MS, (path, own, result)
