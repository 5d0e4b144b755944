"""Available CPUs from affinity and cgroup quotas; settings from env and flags."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from artemis.service.cli import resolve_settings
from artemis.service.cpu import available_cpus, cgroup_quota_cpus, intra_op_threads
from artemis.service.settings import MIB, ServiceSettings, default_bundle_dir, settings_from_env


def write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_cgroup_v2_quota_on_an_ancestor(tmp_path: Path) -> None:
    write(tmp_path / "proc", "0::/kubepods/pod1/ctr\n")
    write(tmp_path / "cg" / "kubepods" / "pod1" / "cpu.max", "150000 100000\n")
    write(tmp_path / "cg" / "kubepods" / "pod1" / "ctr" / "cpu.max", "max 100000\n")
    assert cgroup_quota_cpus(tmp_path / "cg", tmp_path / "proc") == pytest.approx(1.5)
    assert available_cpus(tmp_path / "cg", tmp_path / "proc") == min(
        2, len(os.sched_getaffinity(0))
    )


def test_cgroup_v1_quota_and_no_quota(tmp_path: Path) -> None:
    write(tmp_path / "proc", "4:cpu,cpuacct:/docker/abc\n")
    write(tmp_path / "cg" / "cpu,cpuacct" / "docker" / "abc" / "cpu.cfs_quota_us", "50000")
    write(tmp_path / "cg" / "cpu,cpuacct" / "docker" / "abc" / "cpu.cfs_period_us", "100000")
    assert cgroup_quota_cpus(tmp_path / "cg", tmp_path / "proc") == pytest.approx(0.5)
    assert available_cpus(tmp_path / "cg", tmp_path / "proc") == 1
    assert cgroup_quota_cpus(tmp_path / "none", tmp_path / "missing") is None


def test_intra_op_threads() -> None:
    assert intra_op_threads(8, 2) == 4
    assert intra_op_threads(2, 4) == 1
    assert intra_op_threads(8, 2, requested=3) == 3


def test_env_then_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = {"ARTEMIS_PORT": "9001", "ARTEMIS_API_KEY": "k", "ARTEMIS_BATCH_WAIT_MS": "5"}
    settings = settings_from_env(env)
    assert settings.port == 9001 and settings.api_key == "k" and settings.batch_wait_ms == 5.0
    assert settings.max_body_bytes == 32 * MIB
    with pytest.raises(ValueError, match="ARTEMIS_PORT"):
        settings_from_env({"ARTEMIS_PORT": "eighty"})
    with pytest.raises(ValueError, match="workers=0"):
        ServiceSettings(workers=0)
    assert settings.expert_parallelism is None  # timed at warm-up
    assert settings_from_env({"ARTEMIS_EXPERT_PARALLELISM": "3"}).expert_parallelism == 3
    with pytest.raises(ValueError, match="expert_parallelism=0"):
        ServiceSettings(expert_parallelism=0)
    monkeypatch.setenv("ARTEMIS_PORT", "9002")
    monkeypatch.setenv("ARTEMIS_WORKERS", "3")
    cli = resolve_settings(
        ["--port", "9003", "--bundle", str(tmp_path), "--expert-parallelism", "2"]
    )
    assert cli.port == 9003 and cli.workers == 3 and cli.bundle_dir == tmp_path
    assert cli.expert_parallelism == 2


def test_default_bundle(tmp_path: Path) -> None:
    assert default_bundle_dir({"ARTEMIS_DEMO_BUNDLE": str(tmp_path)}) == tmp_path
    assert default_bundle_dir({}).parts[-2:] == ("bundles", "artemis-demo")
