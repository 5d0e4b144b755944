"""Client SDK fixtures: the cached test bundle, a scene on disk, real server processes."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "e2e"))

from service_bundle import BundleFiles, bundle_files, scene_dir
from service_server import ServerProcess

API_KEY = "client-test-key"
MAX_SAMPLES = 64

__all__ = ["bundle_files", "scene_dir"]


@pytest.fixture(scope="session")
def api_key() -> str:
    return API_KEY


@pytest.fixture(scope="session")
def max_samples() -> int:
    return MAX_SAMPLES


def _serve(bundle: BundleFiles, tmp: Path, name: str, **env: str) -> Iterator[ServerProcess]:
    server = ServerProcess(bundle.bundle, tmp / f"{name}.log", **env)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def server(bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory):
    """An open server with a small admission queue, so that overload is reachable."""
    yield from _serve(
        bundle_files,
        tmp_path_factory.mktemp("client-server"),
        "open",
        ARTEMIS_WORKERS="1",
        ARTEMIS_QUEUE_SIZE="1",
        ARTEMIS_MAX_SAMPLES=str(MAX_SAMPLES),
        ARTEMIS_MAX_BODY_BYTES=str(4 * 2**20),
    )


@pytest.fixture(scope="module")
def secured_server(bundle_files: BundleFiles, tmp_path_factory: pytest.TempPathFactory):
    """A server that requires ``Authorization: Bearer API_KEY``."""
    yield from _serve(
        bundle_files, tmp_path_factory.mktemp("client-auth"), "auth", ARTEMIS_API_KEY=API_KEY
    )
