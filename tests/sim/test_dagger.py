"""``artemis train dagger`` for real on a tiny world: two iterations with the shipped demo
checkpoint as the first student, the PDM-Closed teacher, real rollouts, labels, fine-tuning and
closed-loop selection; the β-mixing planner and the capped buffer on their own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from artemis.dagger import _buffer
from artemis.sim.planners import PlanQuery
from artemis.sim.teacher import MixedPlanner, rejoin

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop_split import SPLIT, generate

ROOT = Path(__file__).resolve().parents[2]
DEMO_CHECKPOINT = ROOT / "bundles" / "artemis-demo.pt"


class _Fixed:
    needs_sensors = False

    def __init__(self, value: float) -> None:
        self.value = value

    def plan(self, query: PlanQuery) -> np.ndarray:
        return np.full((8, 3), self.value)


class _Scene:
    def __init__(self, token: str) -> None:
        self.frames = [{"log_name": "log", "token": token}]
        self.current_index = 0


def test_beta_mixing_executes_the_teacher_about_beta_of_the_calls() -> None:
    planner = MixedPlanner(_Fixed(0.0), _Fixed(1.0), beta=0.3, seed=5)
    picks = [planner.plan(PlanQuery(_Scene(f"t{k}"), np.zeros(11)))[0, 0] for k in range(2000)]
    assert 0.26 < float(np.mean(picks)) < 0.34
    again = [planner.plan(PlanQuery(_Scene(f"t{k}"), np.zeros(11)))[0, 0] for k in range(50)]
    assert again == picks[:50]  # the same call draws the same
    assert MixedPlanner(_Fixed(0.0), _Fixed(1.0), 0.0).plan(PlanQuery(_Scene("a"), None))[0, 0] == 0
    with pytest.raises(ValueError, match="beta"):
        MixedPlanner(_Fixed(0.0), _Fixed(1.0), 1.5)


def test_the_rejoin_fades_the_offset_and_heads_where_it_goes() -> None:
    poses = np.zeros((8, 3))
    poses[:, 0] = np.arange(1, 9) * 5.0
    poses[:, 1] = -1.0  # the centreline 1 m right of the ego
    out = rejoin(poses, rejoin_s=3.0)
    assert out[0, 1] > -0.1  # starts beside the ego
    assert out[-1, 1] == pytest.approx(-1.0)  # ends on the centreline
    assert np.all(np.diff(out[:, 1]) <= 1e-12)  # moves over monotonically
    assert out[2, 2] < 0  # heading toward the centreline while it moves over
    np.testing.assert_allclose(out[:, 0], poses[:, 0])
    centred = poses.copy()
    centred[:, 1] = 0.0
    np.testing.assert_allclose(rejoin(centred), centred, atol=1e-9)  # on the lane: PDM's plan


def test_the_buffer_keeps_the_newest_splits_within_the_cap() -> None:
    rows = [{"split": f"d-{i}", "label": {"kept": k}} for i, k in enumerate((50, 40, 30, 0))]
    assert _buffer(rows, 100) == ["d-1", "d-2"]
    assert _buffer(rows, 10) == ["d-2"]  # the newest always
    assert _buffer(rows, 1000) == ["d-0", "d-1", "d-2"]


@pytest.mark.slow
def test_two_dagger_iterations_on_a_tiny_world(tmp_path: Path) -> None:
    data = generate(tmp_path / "data")
    out = tmp_path / "dagger"
    command = [
        sys.executable, "-m", "artemis.cli", "train", "dagger", "--data", str(data),
        "--split", SPLIT, "--base-splits", SPLIT, "--val-split", SPLIT + "-val",
        "--init", str(DEMO_CHECKPOINT), "--out", str(out), "--iterations", "2",
        "--scenarios", "2", "--states", "3", "--every", "4", "--steps", "2",
        "--batch-size", "2", "--val-scenarios", "2", "--workers", "1", "--buffer-cap", "2",
    ]  # fmt: skip
    refused = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    assert refused.returncode != 0  # the validation split does not exist yet
    from dataclasses import replace

    from artemis.world.synthetic.config import WorldConfig
    from artemis.world.synthetic.generate import generate_split

    config = WorldConfig()
    config = replace(
        config, sensors=replace(config.sensors, rendered_cameras=("CAM_F0", "CAM_L0", "CAM_R0"))
    )
    list(generate_split(data, SPLIT + "-val", 2, 78, config))
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    state = json.loads((out / "dagger.json").read_text())
    assert len(state["iterations"]) == 2
    first, second = state["iterations"]
    assert first["beta"] == 0.5 and second["beta"] == 0.25
    for row in (first, second):
        assert row["collect"]["rollouts"] == 2 and row["collect"]["failed"] == 0
        assert row["label"]["samples"] <= 3
        assert Path(row["checkpoint"]).exists()
        assert 0.0 <= row["val"]["cls_r"]["mean"] <= 1.0
    assert "initial" in state and state["best"]["iteration"] in (-1, 0, 1)
    assert (out / "dagger.png").exists()
    # a rerun finds everything done and keeps it
    again = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert again.returncode == 0
    assert json.loads((out / "dagger.json").read_text())["iterations"] == state["iterations"]
