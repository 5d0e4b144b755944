"""What every benchmark records beside its figures, and how it writes them."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

from artemis.service.execution import BF16_CPU_FLAGS, INT8_DOT_CPU_FLAGS, cpu_flags

# The instruction sets that decide which kernels run (fp32 FMA width, int8 dot products, bf16):
# a figure measured with AMX says nothing about a CPU with AVX2 only.
ISA_FLAGS = ("avx2", "fma", "avx512f", *INT8_DOT_CPU_FLAGS, *BF16_CPU_FLAGS)


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The first processor's ``model name`` (the architecture where /proc/cpuinfo is absent)."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.machine()


def machine() -> dict[str, Any]:
    """CPUs, platform and the load average now (benchmarks share the machine: say how much)."""
    return {
        "cpus": os.cpu_count(),
        "cpu_model": cpu_model(),
        "cpu_isa": sorted(flag for flag in ISA_FLAGS if flag in cpu_flags()),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "note": "shared 2-core development machine: other jobs ran beside the benchmark, so "
        "compare the figures of one run with each other, not with other runs",
        "load_avg_start": list(os.getloadavg()),
    }


def emit(result: dict[str, Any], out: Path | None) -> None:
    """Add the closing load average, print the JSON and write it to ``out`` when given."""
    result.setdefault("machine", {})["load_avg_end"] = list(os.getloadavg())
    text = json.dumps(result, indent=2, default=float)
    print(text)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
