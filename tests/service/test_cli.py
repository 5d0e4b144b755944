"""``artemis serve`` refuses a missing or corrupt bundle with one clear line and exit code 2."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from service_bundle import BundleFiles

ROOT = Path(__file__).resolve().parents[2]


def serve(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "artemis.cli", "serve", "--port", "0", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


def test_missing_bundle(tmp_path: Path) -> None:
    result = serve("--bundle", str(tmp_path / "nope"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not exist" in lines[0], result.stderr


def test_default_demo_bundle_location_is_named(tmp_path: Path) -> None:
    env = {"PATH": "/usr/bin:/bin", "ARTEMIS_DEMO_BUNDLE": str(tmp_path / "demo")}
    result = serve(env=env)
    assert result.returncode == 2
    assert "demo bundle" in result.stderr and str(tmp_path / "demo") in result.stderr


def test_corrupt_graph(bundle_files: BundleFiles, tmp_path: Path) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(bundle_files.bundle, bundle)
    with open(bundle / "expert_1.onnx", "r+b") as handle:
        handle.seek(100)
        handle.write(b"\x00\x01\x02")
    result = serve("--bundle", str(bundle))
    assert result.returncode == 2
    assert "checksum mismatch" in result.stderr and "expert_1" in result.stderr


def test_bad_flag_value() -> None:
    result = serve("--port", "not-a-port")
    assert result.returncode == 2 and "--port" in result.stderr
