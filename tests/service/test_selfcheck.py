"""``python -m artemis.service.selfcheck``: what the Docker build runs on the slimmed image."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from artemis.core.manifest import BundleError
from artemis.service.selfcheck import check

DEMO_BUNDLE = Path(__file__).resolve().parents[2] / "bundles" / "artemis-demo"


def test_selfcheck_decodes_and_plans_with_the_demo_bundle() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "artemis.service.selfcheck", str(DEMO_BUNDLE)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"selfcheck: JPEG/PNG decode, {DEMO_BUNDLE} loads and plans"


def test_selfcheck_fails_on_a_missing_bundle(tmp_path: Path) -> None:
    with pytest.raises(BundleError):
        check(tmp_path / "no-bundle")
