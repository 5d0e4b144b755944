"""What every benchmark records beside its figures, and how it writes them.

Every ``bench/*.py`` that writes a result takes ``machine()`` when its run starts, stores it as
the result's ``"machine"`` and writes through ``emit()``, which adds the closing load average
and refuses a result that names no machine.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from artemis.service.execution import BF16_CPU_FLAGS, INT8_DOT_CPU_FLAGS, cpu_flags

# The instruction sets that decide which kernels run (fp32 FMA width, int8 dot products, bf16):
# a figure measured with AMX says nothing about a CPU with AVX2 only.
ISA_FLAGS = ("avx2", "fma", "avx512f", *INT8_DOT_CPU_FLAGS, *BF16_CPU_FLAGS)
# What a result's "machine" must hold for its figures to name their machine.
REQUIRED = ("cpu_model", "cpu_isa", "cpus", "load_avg_start")
LOADAVG = Path("/proc/loadavg")


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The first processor's ``model name`` (the architecture where /proc/cpuinfo is absent)."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.machine()


def load_average(loadavg: Path = LOADAVG) -> list[float]:
    """The 1, 5 and 15 minute load averages of /proc/loadavg (``os.getloadavg`` elsewhere)."""
    try:
        return [float(v) for v in loadavg.read_text().split()[:3]]
    except OSError:
        return [round(v, 2) for v in os.getloadavg()]


def machine(**extra: Any) -> dict[str, Any]:
    """The machine as a run starts: CPU model, ISA flags, cores, platform and the load average
    now (benchmarks share the machine: say how much). Call it before measuring; ``extra``
    entries (versions, thread counts) are added."""
    return {
        "cpu_model": cpu_model(),
        "cpu_isa": sorted(flag for flag in ISA_FLAGS if flag in cpu_flags()),
        "cpus": os.cpu_count(),
        "cpus_available": len(os.sched_getaffinity(0)),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "load_avg_start": load_average(),
        "note": "other jobs may share this machine (see the load averages): compare the figures "
        "of one run with each other, not with other runs",
        **extra,
    }


def emit(
    result: dict[str, Any],
    out: Path | None,
    headline: str | tuple[str, ...] | None = None,
    indent: int = 2,
) -> None:
    """Add the closing load average, write the JSON to ``out`` when given and print it (only
    its ``headline`` entries, when named). Refuses a result whose ``"machine"`` is not
    ``machine()``'s record."""
    record = result.get("machine")
    missing = [key for key in REQUIRED if key not in (record or {})]
    if missing:
        raise ValueError(f"the result's 'machine' lacks {missing}: take machine() at the start")
    record["load_avg_end"] = load_average()
    text = json.dumps(result, indent=indent, default=float)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    if headline is None:
        print(text)
        return
    shown = result[headline] if isinstance(headline, str) else {k: result[k] for k in headline}
    print(json.dumps(shown, indent=indent, default=float), f"-> {out}")
