"""docs/deploy.md quotes the committed rolling-restart result as it is, and keeps the heading
that the Open Inference Protocol's documentation fills."""

from __future__ import annotations

import json
import re

import pytest
from deploy_manifests import ROOT

DOC = ROOT / "docs" / "deploy.md"
RESULT = ROOT / "bench" / "results" / "rolling_restart.json"


def table_row(mode: str) -> list[str]:
    (row,) = re.findall(rf"^\| `{mode}` \|(.*)\|$", DOC.read_text(), flags=re.M)
    return [cell.strip() for cell in row.split("|")]


def latency_cell(latency: dict[str, float]) -> str:
    return " / ".join(f"{latency[k]:.0f}" for k in ("p50", "p99", "max")) + " ms"


@pytest.mark.parametrize("mode", ["sigterm", "prestop"])
def test_the_rolling_restart_table_is_the_result(mode: str) -> None:
    result = json.loads(RESULT.read_text())["modes"][mode]
    requests, failed, lost, mismatched, redispatches, steady, roll, roll_s = table_row(mode)
    assert int(requests) == result["requests"]
    assert (int(failed), int(lost)) == (result["failed"], result["lost"])
    assert int(mismatched.split()[0]) == result["mismatched"]
    assert int(redispatches) == result["haproxy"]["redispatches"]
    assert steady == latency_cell(result["latency_ms"]["steady"])
    assert roll == latency_cell(result["latency_ms"]["roll"])
    assert roll_s == f"{result['roll_s']:.1f} s"


def test_the_machine_and_its_load_are_named() -> None:
    machine = json.loads(RESULT.read_text())["machine"]
    text = " ".join(DOC.read_text().split())
    assert f"{machine['cpus']}-core {machine['cpu_model']}" in text
    start, end = machine["load_avg_start"][0], machine["load_avg_end"][0]
    assert f"load average {start:.1f} at the start and {end:.1f} at the end" in text


def test_the_open_inference_protocol_section_is_there() -> None:
    assert re.search(r"^## Open Inference Protocol v2$", DOC.read_text(), flags=re.M)
