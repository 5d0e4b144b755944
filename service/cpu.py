"""How many CPUs this process may really use: affinity mask and cgroup (v1/v2) CPU quota.

onnxruntime sizes its pool from the host's cores and ignores container quotas,
so the service sizes it from this number instead.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")
PROC_SELF_CGROUP = Path("/proc/self/cgroup")


def affinity_cpus() -> int:
    """CPUs in this process's affinity mask (``os.cpu_count()`` where unsupported)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def _ancestors(root: Path, relative: str) -> list[Path]:
    """``root/relative`` and each parent up to ``root`` (a quota may sit on any ancestor)."""
    parts = [p for p in relative.strip("/").split("/") if p]
    return [root.joinpath(*parts[:i]) for i in range(len(parts), -1, -1)]


def _cgroup_paths(proc_cgroup: Path) -> dict[str, str]:
    """Controller → cgroup path from ``/proc/self/cgroup`` ("" is the v2 unified entry)."""
    text = _read(proc_cgroup) or ""
    paths: dict[str, str] = {}
    for line in text.splitlines():
        pieces = line.split(":", 2)
        if len(pieces) == 3:
            for controller in pieces[1].split(","):
                paths[controller] = pieces[2]
    return paths


def cgroup_quota_cpus(
    root: Path = CGROUP_ROOT, proc_cgroup: Path = PROC_SELF_CGROUP
) -> float | None:
    """The tightest CPU quota (quota ÷ period) over the cgroup and its ancestors, or None."""
    paths = _cgroup_paths(proc_cgroup)
    quotas: list[float] = []
    for directory in _ancestors(root, paths.get("", "/")):
        text = _read(directory / "cpu.max")
        if text:
            quota, _, period = text.partition(" ")
            if quota != "max" and period:
                quotas.append(int(quota) / int(period))
    for mount in ("cpu", "cpu,cpuacct", "cpuacct,cpu"):
        for directory in _ancestors(root / mount, paths.get("cpu", "/")):
            quota_text = _read(directory / "cpu.cfs_quota_us")
            period_text = _read(directory / "cpu.cfs_period_us")
            if quota_text and period_text and int(quota_text) > 0:
                quotas.append(int(quota_text) / int(period_text))
    return min(quotas) if quotas else None


def available_cpus(root: Path = CGROUP_ROOT, proc_cgroup: Path = PROC_SELF_CGROUP) -> int:
    """min(affinity, ceil(cgroup quota)), at least 1."""
    cpus = affinity_cpus()
    quota = cgroup_quota_cpus(root, proc_cgroup)
    if quota is not None:
        cpus = min(cpus, max(1, math.ceil(quota)))
    return max(1, cpus)


def intra_op_threads(cpus: int, workers: int, requested: int | None = None) -> int:
    """Threads per run so that concurrent runs × threads stays within the CPUs."""
    if requested is not None:
        return requested
    return max(1, cpus // max(1, workers))
