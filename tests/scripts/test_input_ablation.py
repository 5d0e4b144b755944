"""scripts/input_ablation.py: the blanked inputs, and a run of a demo-size model on a tiny split."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from script_loader import load_script

from artemis.model.checkpoint import build_model
from artemis.model.config import demo_config
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.evaluate import NAVTEST_FILTER
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

ablation = load_script("input_ablation")


def test_blanked_inputs_keep_each_images_mean_colour_and_empty_the_lidar() -> None:
    camera, lidar = torch.rand(2, 3, 8, 16), torch.rand(2, 1, 4, 4)
    as_is = ablation.blanked(camera, lidar, "as_is")
    assert as_is[0] is camera and as_is[1] is lidar
    blank, same = ablation.blanked(camera, lidar, "camera_blank")
    assert torch.allclose(blank.mean(dim=(2, 3)), camera.mean(dim=(2, 3)))
    assert torch.all(blank.std(dim=(2, 3)) < 1e-6) and same is lidar
    kept, empty = ablation.blanked(camera, lidar, "lidar_empty")
    assert kept is camera and not empty.any()
    blank, empty = ablation.blanked(camera, lidar, "both_blank")
    assert torch.all(blank.std(dim=(2, 3)) < 1e-6) and not empty.any()


def test_every_layout_and_variant_is_reported(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cfg = WorldConfig().with_mix({"curve": 1, "roundabout": 1}, None)
    list(generate_split(data, "tiny", 2, 7072, cfg, workers=2))
    torch.manual_seed(0)
    config = demo_config()
    weights = tmp_path / "weights.pt"
    torch.save({"config": config.to_dict(), "model": build_model(config).state_dict()}, weights)
    out = tmp_path / "ablation.json"
    args = ["--checkpoint", str(weights), "--data", str(data), "--split", "tiny", "--out", str(out)]
    assert ablation.main(args) == 0
    result = json.loads(out.read_text())["by_layout"]
    tokens = SceneLoader(data, "tiny", NAVTEST_FILTER).tokens
    assert sum(row["tokens"] for row in result.values()) == len(tokens) > 0
    for row in result.values():
        assert set(row) == {"tokens", *ablation.VARIANTS}
        errors = [row[v]["abs_dy_4s_m"] for v in ablation.VARIANTS]
        assert all(e >= 0 for e in errors) and len(set(errors)) > 1  # the inputs reach the plan
