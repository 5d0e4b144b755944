"""scripts/compare_evals.py on real ``artemis eval`` folders of a small synthetic split."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from script_loader import load_script

from artemis.evaluate import main as eval_main
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT = "few"

compare = load_script("compare_evals")


def evaluate(root: Path, split: str, planner: str) -> Path:
    out = root / "eval" / f"{split}-{planner}"
    args = ["--data", str(root), "--split", split, "--out", str(out), "--planner", planner]
    args += ["--cache", str(root / f"metric-cache-{split}"), "--no-progress", "--workers", "2"]
    assert eval_main(args) == 0
    return out


@pytest.fixture(scope="module")
def evals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("few")
    cfg = WorldConfig().with_mix({"curve": 1, "t_junction": 1, "straight": 1}, None)
    list(generate_split(root, SPLIT, 3, 7073, cfg, sensors=False, workers=2))
    list(generate_split(root, "other", 1, 7074, cfg, sensors=False, workers=1))
    folders = {p: evaluate(root, SPLIT, p) for p in ("human", "constant-velocity")}
    folders["other"] = evaluate(root, "other", "human")
    return folders


def test_intervals_differences_and_json(evals: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "compare.json"
    args = [f"--base=cv={evals['constant-velocity']}", f"--eval=human={evals['human']}"]
    args += [f"--eval=cv_again={evals['constant-velocity']}", "--out", str(out)]
    assert compare.main([*args, "--resamples", "500"]) == 0
    assert "ahead in" in capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["logs"] == 3 and report["split"] == SPLIT and report["resamples"] == 500
    tokens = json.loads((evals["constant-velocity"] / "results.json").read_text())["tokens"]
    for metric in compare.METRICS:
        base = report["base"][metric]
        values = [row[metric] for row in tokens.values() if row["valid"]]
        assert base["mean"] == pytest.approx(np.mean(values))
        low, high = base["interval"]
        assert min(values) <= low <= base["mean"] <= high <= max(values)
        same = report["others"]["cv_again"][metric]
        assert same["difference"] == 0.0 and same["interval"] == [0.0, 0.0]
        assert same["ahead_share"] == 0.0
        human = report["others"]["human"][metric]
        assert human["difference"] == pytest.approx(human["mean"] - base["mean"])
        assert human["difference"] > 0 and human["interval"][0] <= human["difference"]


def test_bad_inputs_are_named(evals: dict[str, Path], tmp_path: Path, capsys) -> None:
    other = [f"--base=h={evals['human']}", f"--eval=o={evals['other']}"]
    assert compare.main(other) == 2
    assert "different splits" in capsys.readouterr().out
    assert compare.main([f"--base=x={tmp_path}"]) == 2
    assert "no results.json" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        compare.main(["--base", "no-folder"])
