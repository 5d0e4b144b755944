"""Which sensor a model steers by: its plans with the camera or the LiDAR input blanked, by layout.

For every road layout of the split's scenario labels, the mean absolute error at 4 s of the
planned pose against the human's, sideways (y) and along (x) the ego frame, with the inputs as
they are, with the camera replaced by its mean colour, with an empty LiDAR histogram, and with
both. A layout whose error does not grow without the camera is one the model does not read from
the camera.

    python scripts/input_ablation.py --checkpoint bundles/artemis-demo.pt --data DATA \
        --split val-large --out ablation.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from artemis.model.checkpoint import load_model
from artemis.model.data.cache import compute_features
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.breakdown import split_token_labels
from artemis.world.scoring.evaluate import NAVTEST_FILTER

BATCH = 32
VARIANTS = ("as_is", "camera_blank", "lidar_empty", "both_blank")


def blanked(camera: torch.Tensor, lidar: torch.Tensor, variant: str) -> tuple[torch.Tensor, ...]:
    """The inputs of ``variant``: the camera as its per-image mean colour, the LiDAR as zeros."""
    if variant in ("camera_blank", "both_blank"):
        camera = camera.mean(dim=(2, 3), keepdim=True).expand_as(camera).contiguous()
    if variant in ("lidar_empty", "both_blank"):
        lidar = torch.zeros_like(lidar)
    return camera, lidar


@torch.no_grad()
def errors_at_horizon(model, config, scenes: list) -> dict[str, dict[str, float]]:
    """Mean |Δy| and |Δx| at the last pose (4 s) per variant over ``scenes``."""
    last = config.features.trajectory.num_poses - 1
    human = np.stack([s.ego_future_trajectory(last + 1) for s in scenes])[:, last, :2]
    planned: dict[str, list[np.ndarray]] = {v: [] for v in VARIANTS}
    for i in range(0, len(scenes), BATCH):
        feats = [compute_features(s, config.features) for s in scenes[i : i + BATCH]]
        batch = {k: torch.as_tensor(np.stack([f[k] for f in feats])) for k in feats[0]}
        for variant in VARIANTS:
            camera, lidar = blanked(batch["camera"], batch["lidar"], variant)
            plan = model(camera, lidar, batch["status"])["trajectory"]
            planned[variant].append(plan[:, last, :2].double().numpy())
    out = {}
    for variant, poses in planned.items():
        delta = np.abs(np.concatenate(poses) - human)
        out[variant] = {
            "abs_dy_4s_m": float(delta[:, 1].mean()),
            "abs_dx_4s_m": float(delta[:, 0].mean()),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="training or weights-only")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--out", type=Path, help="write the figures as JSON")
    args = p.parse_args(argv)
    model, config = load_model(args.checkpoint)
    labels = split_token_labels(args.data, args.split, NAVTEST_FILTER)
    loader = SceneLoader(args.data, args.split, NAVTEST_FILTER)
    by_layout: dict[str, list[str]] = {}
    for token in loader.tokens:
        by_layout.setdefault(labels[token]["layout"], []).append(token)
    result = {}
    print("mean |dy| at 4 s (m)")
    print(f"{'layout':<12}{'tokens':>7}  " + "  ".join(VARIANTS))
    for layout, tokens in sorted(by_layout.items()):
        scenes = [loader.get_scene(t) for t in tokens]
        result[layout] = {"tokens": len(tokens), **errors_at_horizon(model, config, scenes)}
        row = "  ".join(f"{result[layout][v]['abs_dy_4s_m']:>{len(v)}.2f}" for v in VARIANTS)
        print(f"{layout:<12}{len(tokens):>7}  {row}")
    if args.out is not None:
        meta = {"checkpoint": str(args.checkpoint), "data": str(args.data), "split": args.split}
        args.out.write_text(json.dumps({**meta, "by_layout": result}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
