"""``scripts/paper_tables.py`` end to end on its tiny smoke benchmark: data, training, scoring,
the per-row JSON with its commands, resuming, and the report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from script_loader import load_script

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "paper_tables.py"
ROWS = (
    "main-artemis-s0",
    "main-transfuser-s0",
    "main-constant-velocity",
    "experts-forced-2",
    "data-480-logs-s0",
)
pytestmark = pytest.mark.slow


def _tables(work: Path, results: Path, *args: str) -> str:
    command = [sys.executable, str(SCRIPT), "--work", str(work), "--results", str(results)]
    done = subprocess.run(
        [*command, "--smoke", *args], capture_output=True, text=True, timeout=900, cwd=ROOT
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


def test_rows_train_score_resume_and_report(tmp_path: Path) -> None:
    work, results = tmp_path / "work", tmp_path / "docs" / "results"
    _tables(work, results, "run", "--rows", *ROWS)
    for key in ROWS:
        row = json.loads((results / f"{key}.json").read_text())
        assert row["tokens"] > 0 and 0 <= row["means"]["pdms"] <= 1, key
        assert all(c.startswith("artemis ") for c in row["commands"]), row["commands"]
    trained = json.loads((results / "main-artemis-s0.json").read_text())
    assert [c.split()[1] for c in trained["commands"]] == ["train", "eval"]
    assert "--seed 0" in trained["commands"][0] and "--by scenario" in trained["commands"][1]
    routing = trained["routing"]
    assert routing["experts"] == 5 and abs(sum(routing["share"]) - 1) < 1e-9
    assert len(routing["entropy_per_step"]) == 8
    forced = json.loads((results / "experts-forced-2.json").read_text())
    assert forced["routing"]["share"][2] == pytest.approx(1.0)
    assert "--force-expert 2" in forced["commands"][0]
    transfuser = json.loads((results / "main-transfuser-s0.json").read_text())
    assert transfuser["preset"] == "demo-transfuser"

    more_data = json.loads((results / "data-480-logs-s0.json").read_text())
    assert (
        more_data["train_split"] == "train-large"
        and "--split train-large" in more_data["commands"][0]
    )
    assert set(more_data["splits"]) == {"train-large", "val", "test"}
    assert (work / "data" / "navsim_logs" / "train-large").is_dir()

    again = _tables(work, results, "run", "--rows", *ROWS)
    assert all(f"{key}: done" in again for key in ROWS)

    _tables(work, results, "report")
    report = (tmp_path / "docs" / "results.md").read_text()
    assert "| ARTEMIS | 1 |" in report and "| Transfuser-style | 1 |" in report
    assert "EPDMS (NAVSIM v2)" in report
    assert "expert_2 alone" in report and "Router entropy per step" in report
    assert (results / "main.png").read_bytes()[:4] == b"\x89PNG"
    assert (results / "proposals.png").is_file()


def test_the_steps_row_doubles_both_stages() -> None:
    tables = load_script("paper_tables")
    base, doubled = (
        tables.ROWS["main-artemis-s0"].schedule,
        tables.ROWS["data-2x-steps-s0"].schedule,
    )
    assert doubled == {**base, "steps-perception": 600, "steps-e2e": 3000}
    assert tables.ROWS["scale-top-1-s0"].changes == {"planner.top_k": 1}
