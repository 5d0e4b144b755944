"""scripts/lateral_errors.py on a small synthetic split of curves and straight roads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from script_loader import load_script

from artemis.evaluate import main as eval_main
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT = "bends"


lateral = load_script("lateral_errors")


@pytest.fixture(scope="module")
def evals(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    root = tmp_path_factory.mktemp("bends")
    cfg = WorldConfig().with_mix({"curve": 3, "straight": 1}, None)  # seed 7072: 2 curves
    list(generate_split(root, SPLIT, 3, 7072, cfg, sensors=False, workers=2))
    folders = {}
    for planner in ("human", "constant-velocity", "constant-turn-rate"):
        folders[planner] = root / "eval" / planner
        args = ["--data", str(root), "--split", SPLIT, "--out", str(folders[planner])]
        args += ["--cache", str(root / "metric-cache")]
        assert eval_main([*args, "--planner", planner, "--no-progress", "--workers", "2"]) == 0
    return root, folders


def test_human_is_exact_and_straight_ahead_never_turns(evals, tmp_path: Path, capsys) -> None:
    root, folders = evals
    out = tmp_path / "lateral.json"
    args = ["--data", str(root), "--split", SPLIT, "--out", str(out)]
    args += [f"--eval={name}={folder}" for name, folder in folders.items()]
    assert lateral.main(args) == 0
    assert "curve" in capsys.readouterr().out
    result = json.loads(out.read_text())["by_layout"]
    assert set(result) >= {"curve", "all"}
    human, straight, ctrv = (result["curve"][n] for n in folders)
    assert human["abs_dy_4s_m"] == 0.0 and human["dy_ratio_4s"] == pytest.approx(1.0)
    assert human["turning_tokens"] > 0 and straight["dy_ratio_4s"] == 0.0
    assert ctrv["abs_dy_4s_m"] < straight["abs_dy_4s_m"]  # the current curvature helps
    assert result["all"]["human"]["tokens"] == sum(
        rows["human"]["tokens"] for layout, rows in result.items() if layout != "all"
    )
