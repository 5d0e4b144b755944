"""Plans the scorer refuses, with the reason (issue 32): non-finite values, and poses out of range
(x or y beyond ``MAX_POSE_M`` of the ego). The devkit fails on non-finite poses too (per token,
then its one-stage script aborts); it scores any finite pose, and from ~1e10 m on its results and
ours are decided by rounding, which is why ours refuses them (scripts/agreement_sweep.py
records both sides' behaviour)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from artemis.evaluate import main as eval_main
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.trajectory import MAX_POSE_M, TrajectoryError, check_poses

CFG = ScoringConfig()
GOOD = np.column_stack([np.arange(1.0, 9.0), np.zeros(8), np.zeros(8)])


def _with(row: int, column: int, value: float) -> np.ndarray:
    poses = GOOD.copy()
    poses[row, column] = value
    return poses


@pytest.mark.parametrize(
    ("poses", "message"),
    [
        (_with(3, 1, math.nan), r"non-finite values in pose\(s\) \[3\]"),
        (_with(7, 0, math.inf), r"non-finite values in pose\(s\) \[7\]"),
        (_with(2, 2, -math.inf), r"non-finite values in pose\(s\) \[2\]"),
        (_with(5, 1, 1e30), r"pose\(s\) \[5\] out of range: x or y beyond 10000 m"),
        (_with(0, 0, -2 * MAX_POSE_M), r"pose\(s\) \[0\] out of range"),
    ],
)
def test_refused_with_the_pose_named(poses, message):
    with pytest.raises(TrajectoryError, match=message):
        check_poses(poses, CFG, "token t")


def test_in_range_values_are_scored():
    assert check_poses(_with(7, 0, MAX_POSE_M), CFG) is not None
    assert check_poses(_with(4, 2, 1e4), CFG) is not None  # any finite heading is an angle


def test_eval_refuses_the_file_in_one_line(navsim_micro, tmp_path, capsys):
    # The file is checked whole before any token is scored: tokens need not be the split's.
    table = {"a": _with(3, 1, 1e12).tolist(), "b": [[0.0, math.nan, 0.0]] * 8, "c": GOOD.tolist()}
    path = tmp_path / "plans.json"
    path.write_text(json.dumps(table))
    code = eval_main(
        [
            "--data",
            str(navsim_micro),
            "--split",
            "mini",
            "--out",
            str(tmp_path / "out"),
            "--trajectories",
            str(path),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"artemis eval: {path}: 2 malformed trajectories")
    assert "out of range" in err and "non-finite values in pose(s) [0, 1, 2, 3" in err
    assert "Traceback" not in err
