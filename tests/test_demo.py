"""``artemis demo`` (``make demo``): the shipped bundle plans the shipped example scene, close to
what the human driver did, prints a summary, draws the plot and never imports torch."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "examples" / "scene"
# The shipped bundle's mean error on the example scene (a right turn it follows) is 0.68 m
# (README, Try it); its ADE on the held-out test split is 0.61 m (manifest.json -> scores,
# docs/demo-bundle.md). Random weights are metres off.
MAX_MEAN_ERROR_M = 2.0


def test_example_scene_is_complete() -> None:
    names = {p.name for p in SCENE.iterdir()}
    assert {"CAM_L0.jpg", "CAM_F0.jpg", "CAM_R0.jpg", "lidar.pcd", "scene.json"} <= names
    info = json.loads((SCENE / "scene.json").read_text())
    assert info["ego"]["driving_command"] in {"left", "straight", "right", "unknown"}
    assert np.asarray(info["human_trajectory"]).shape == (8, 3)
    with Image.open(SCENE / "CAM_F0.jpg") as image:
        assert image.size == (640, 360)


def test_demo_plans_the_example_scene_without_torch(tmp_path: Path) -> None:
    out = tmp_path / "demo.png"
    code = (
        "import sys\n"
        "from artemis.demo import main\n"
        f"code = main(['--out', {str(out)!r}])\n"
        "assert 'torch' not in sys.modules, 'artemis demo imported torch'\n"
        "sys.exit(code)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr[-3000:]
    text = result.stdout
    assert "plan of artemis-demo" in text and "for command 'right'" in text
    error = re.search(r"against the reference: mean error ([\d.]+) m", text)
    assert error, text
    assert float(error.group(1)) < MAX_MEAN_ERROR_M, text
    assert "expert proposals, final (x, y): expert_0" in text
    assert re.search(r"^perception: \d+ agents? with score", text, flags=re.M), text
    assert text.rstrip().endswith(f"plot: {out}")
    with Image.open(out) as image:
        assert image.size[0] >= 1500 and image.size[1] >= 1000
    assert result.stderr == "", result.stderr
