"""Start-up verifies the bundle once: every graph and the manifest are hashed a single time."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service_bundle import BundleFiles

from artemis.core import manifest as manifest_module
from artemis.core.manifest import MANIFEST_FILE
from artemis.service.app import create_app
from artemis.service.settings import ServiceSettings


def test_start_hashes_each_bundle_file_once(
    bundle_files: BundleFiles, monkeypatch: pytest.MonkeyPatch
) -> None:
    hashed: Counter[str] = Counter()
    real_sha256 = manifest_module.sha256_file

    def counting_sha256(path: str | Path) -> str:
        hashed[Path(path).name] += 1
        return real_sha256(path)

    monkeypatch.setattr(manifest_module, "sha256_file", counting_sha256)
    settings = ServiceSettings(bundle=bundle_files.bundle, threads=1, warmup_runs=0)
    with TestClient(create_app(settings)) as client:
        state = client.app.state.service
        assert state.manifest is state.runtime.manifest
        assert (
            state.digest == state.runtime.digest == real_sha256(bundle_files.bundle / MANIFEST_FILE)
        )
    graphs = [spec.file for _, spec in state.manifest.graphs.items()]
    assert hashed == Counter({name: 1 for name in [*graphs, MANIFEST_FILE]})
