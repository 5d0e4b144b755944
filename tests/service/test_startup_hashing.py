"""Start-up verifies the bundle once: every graph and the manifest are hashed a single time."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_bundle import BundleFiles

from artemis.core import manifest as manifest_module
from artemis.core.manifest import MANIFEST_FILE
from artemis.service.app import create_app
from artemis.service.loaded_bundle import load_bundle
from artemis.service.runtime import PlannerRuntime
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


def test_a_bundle_loaded_before_start_is_not_read_again(
    bundle_files: BundleFiles, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``artemis serve`` loads and verifies the bundle, then hands it to the app."""
    loaded = load_bundle(bundle_files.bundle)
    reads: Counter[str] = Counter()
    real_sha256, real_parse = manifest_module.sha256_file, manifest_module.parse_manifest

    def counting_sha256(path: str | Path) -> str:
        reads[f"hash {Path(path).name}"] += 1
        return real_sha256(path)

    def counting_parse(*args: Any, **kwargs: Any) -> Any:
        reads["parse"] += 1
        return real_parse(*args, **kwargs)

    monkeypatch.setattr(manifest_module, "sha256_file", counting_sha256)
    monkeypatch.setattr(manifest_module, "parse_manifest", counting_parse)
    settings = ServiceSettings(
        bundle=bundle_files.bundle, threads=1, expert_parallelism=1, warmup_runs=0
    )
    with TestClient(create_app(settings, bundle=loaded)) as client:
        state = client.app.state.service
        assert state.manifest is loaded.manifest and state.digest == loaded.digest
    assert reads == Counter()


def test_the_runtime_takes_a_path_or_a_loaded_bundle(bundle_files: BundleFiles) -> None:
    loaded = load_bundle(bundle_files.bundle)
    assert PlannerRuntime(loaded, intra_op_threads=1).manifest is loaded.manifest
    by_path = PlannerRuntime(bundle_files.bundle, intra_op_threads=1)
    assert by_path.digest == loaded.digest and by_path.bundle_dir == loaded.path
    assert os.fspath(loaded) == str(bundle_files.bundle)
