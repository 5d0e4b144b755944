"""What every benchmark records beside its figures, and how it writes them."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any


def machine() -> dict[str, Any]:
    """CPUs, platform and the load average now (benchmarks share the machine: say how much)."""
    return {
        "cpus": os.cpu_count(),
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
