"""scripts/compare_runs.py on real ``artemis sim run`` folders of a small synthetic split."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from script_loader import load_script
from small_world import tiny_config

from artemis.sim.cli import main as sim_main
from artemis.world.synthetic.generate import generate_split

compare = load_script("compare_runs")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("compare-runs")
    list(generate_split(root, "few", 2, 21, tiny_config(), sensors=False))
    out = {}
    for planner in ("constant-velocity", "pdm-closed"):
        out[planner] = root / planner
        args = ["run", "--data", str(root), "--split", "few", "--planner", planner]
        args += ["--out", str(out[planner]), "--workers", "1", "--engine", "local"]
        assert sim_main([*args, "--no-progress"]) == 0
    return out


def test_pairs_every_run_with_the_baseline_per_traffic(runs: dict[str, Path], tmp_path: Path):
    base, other = runs["constant-velocity"], runs["pdm-closed"]
    assert compare.main([str(base), str(other), "--json", str(tmp_path / "c.json")]) == 0
    result = json.loads((tmp_path / "c.json").read_text())
    a, b = compare.scores(compare.ok_rows(base)), compare.scores(compare.ok_rows(other))
    assert set(a) == set(b) == {"non_reactive", "reactive"}
    for traffic in a:
        entry = result["runs"][str(other)][traffic]
        common = sorted(set(a[traffic]) & set(b[traffic]))
        assert entry["common"] == len(common) > 0
        expected = sum(b[traffic][k] - a[traffic][k] for k in common) / len(common)
        assert entry["paired_vs_baseline"]["mean"] == pytest.approx(expected)
        low, high = entry["paired_vs_baseline"]["low"], entry["paired_vs_baseline"]["high"]
        assert low <= expected <= high
        assert result["runs"][str(base)][traffic]["paired_vs_baseline"]["mean"] == 0.0


def test_a_folder_that_is_no_run_is_refused(runs: dict[str, Path], tmp_path: Path, capsys):
    with pytest.raises(SystemExit):
        compare.main([str(runs["pdm-closed"]), str(tmp_path)])
    assert "not an artemis sim run folder" in capsys.readouterr().err
