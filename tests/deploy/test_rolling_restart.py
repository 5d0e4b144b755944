"""Two replicas behind HAProxy, each replaced under load as a rolling update does (SIGTERM,
drain, a new process, ready): no request fails or is lost, and every answer is a single
replica's answer to the same request (bench/bench_rolling_restart.py, short).

Skips where haproxy is not installed (.ci/run installs it). Held to no latency bound, but
health checks on a crowded machine could time out: `make test` runs it alone.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import pytest
from deploy_manifests import ROOT

sys.path.insert(0, str(ROOT / "bench"))

from bench_rolling_restart import MODES, run_roll

pytestmark = [
    pytest.mark.exclusive,
    pytest.mark.skipif(shutil.which("haproxy") is None, reason="haproxy is not installed"),
]


@pytest.mark.parametrize("mode", MODES)
def test_a_rolling_restart_under_load_loses_nothing(mode: str, tmp_path: Path) -> None:
    result: dict[str, Any] = run_roll(mode, clients=3, steady_s=2.0, settle_s=1.0, folder=tmp_path)
    summary = {k: result[k] for k in ("requests", "ok", "failed", "lost", "errors", "haproxy")}
    print(f"\n{mode}: {summary}, latency {result['latency_ms']}")
    assert result["failed"] == 0 and result["lost"] == 0, summary
    assert result["mismatched"] == 0, f"max deviation {result['max_deviation']}"
    assert result["haproxy"]["frontend_requests"] == result["requests"], summary
    assert result["latency_ms"]["roll"]["n"] > 0, "load ran during the roll"
    for step in result["replacements"]:
        assert step["exit_code"] == 0, step
