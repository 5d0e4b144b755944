"""Every benchmark result names its machine: ``bench/results_io.py`` records it, and every
``bench/*.py`` writer takes it at the start of its run and writes through ``emit``."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))

import results_io  # noqa: E402

# bench/*.py that write no result of their own: shared helpers.
HELPERS = {"results_io.py", "http_server.py", "random_bundle.py"}


def test_machine_names_cpu_isa_cores_and_load(tmp_path: Path) -> None:
    record = results_io.machine(threads=3)
    assert set(results_io.REQUIRED) <= set(record)
    assert record["cpu_model"] and record["cpus"] >= 1 and record["threads"] == 3
    assert set(record["cpu_isa"]) <= set(results_io.ISA_FLAGS)
    assert len(record["load_avg_start"]) == 3
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("0.52 1.25 2.50 1/234 5678\n")
    assert results_io.load_average(loadavg) == [0.52, 1.25, 2.5]


def test_emit_adds_the_closing_load_and_refuses_a_result_without_machine(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "results" / "x.json"
    results_io.emit({"machine": results_io.machine(), "speedup": 2.0}, out, headline="speedup")
    written = json.loads(out.read_text())
    assert len(written["machine"]["load_avg_end"]) == 3 and written["speedup"] == 2.0
    assert capsys.readouterr().out.startswith("2.0")
    with pytest.raises(ValueError, match="machine"):
        results_io.emit({"machine": {"cpus": 2}}, tmp_path / "y.json")
    assert not (tmp_path / "y.json").exists()


@pytest.mark.parametrize(
    "script", sorted(p.name for p in BENCH.glob("*.py") if p.name not in HELPERS)
)
def test_every_writer_goes_through_results_io(script: str) -> None:
    text = (BENCH / script).read_text()
    assert re.search(r"^from results_io import .*\bemit\b", text, flags=re.M), script
    assert re.search(r"^from results_io import .*\bmachine\b", text, flags=re.M), script
    assert "machine(" in text, script
    assert not re.search(r"\.write_text\(|json\.dump\(|open\([^)]*['\"]w", text), (
        f"{script} writes a file itself: write the result through results_io.emit"
    )


def test_helpers_write_no_result() -> None:
    for name in HELPERS - {"results_io.py"}:
        text = (BENCH / name).read_text()
        assert not re.search(r"\.write_text\(|json\.dump\(", text), name
