"""Schema fuzzing (CI length): schemathesis ``--checks all`` against a real server's document.

Goal of issue 13: no 5xx, no schema violations (status, content type, headers and body as
documented), every schema-valid request accepted (positive cases get real images through
``fuzz_hooks.py``) and a real share of 200s. The ≥ 5,000-case run is
``bench/reliability.py fuzz`` (bench/results/reliability_fuzz.json).
"""

from __future__ import annotations

import os
from pathlib import Path

from fuzz import FuzzPass, run_fuzz
from service_bundle import BundleFiles
from service_server import serve_until_done

MAX_EXAMPLES = int(os.environ.get("ARTEMIS_FUZZ_EXAMPLES", "75"))
MIN_SHARE_200 = 0.2


def test_schemathesis_finds_nothing(bundle_files: BundleFiles, tmp_path: Path) -> None:
    for server in serve_until_done(
        bundle_files.bundle, tmp_path / "server.log", ARTEMIS_MAX_SAMPLES="2"
    ):
        result = run_fuzz(server.url, [FuzzPass(MAX_EXAMPLES)], tmp_path / "report", seed=13)
        assert result["cases"] >= 200, result
        assert result["server_errors"] == 0, result["failures"]
        assert result["schema_violations"] == 0 and not result["failed_checks"], result["failures"]
        assert result["exit_codes"] == [0], result["output_tail"]
        assert set(result["by_mode"]["positive"]) == {"200"}, result["by_mode"]
        assert result["share_200"] >= MIN_SHARE_200, result["statuses"]
        assert server.get("/healthz").status_code == 200
