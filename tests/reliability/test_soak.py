"""Soak (CI length): 4 closed-loop clients for 60 s against a real server.

Goal of issue 13: no errors (every request gets its own expected status: plans 200, bad input
its 4xx), RSS growth ≤ 10 % after warm-up, flat file-descriptor and thread counts. The
10-minute run is ``bench/reliability.py soak`` (bench/results/reliability_soak.json).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from load import soak, soak_mix
from service_bundle import BundleFiles, plan_body
from service_server import serve_until_done

CLIENTS = 4
DURATION_S = float(os.environ.get("ARTEMIS_SOAK_S", "60"))
WARMUP_S = DURATION_S / 4
MAX_RSS_GROWTH = 0.10
# Flat descriptor counts need the cores to itself: a starved server still holds the sockets of
# answers its clients gave up waiting for (seen once at load 8: 14 -> 16 descriptors, no
# error), so `make test` runs it after the parallel part, alone.
pytestmark = pytest.mark.exclusive


def test_soak_four_clients(bundle_files: BundleFiles, scene_dir: Path, tmp_path: Path) -> None:
    for server in serve_until_done(bundle_files.bundle, tmp_path / "server.log"):
        result = soak(
            server.url,
            server.process.pid,
            soak_mix(plan_body(scene_dir)),
            CLIENTS,
            DURATION_S,
            WARMUP_S,
        )
        assert result["errors"] == 0, result["error_examples"]
        assert result["by_call"]["plan"] >= 10, result["by_call"]
        assert result["rss_growth"] <= MAX_RSS_GROWTH, result["samples"]
        fds, threads = result["fds_after_warmup"], result["threads_after_warmup"]
        assert fds[0] == fds[1] and threads[0] == threads[1], result["samples"]
