"""Benchmark of the synthetic world: generation speed per log and feature-building speed.

Generates ``--scenes`` logs at the default raw image size (640x360, 3 rendered cameras +
LiDAR) on one worker, then times the torch-free features (camera stitch + LiDAR BEV) on every
token. Writes bench/results/world.json.

    .venv/bin/python bench/bench_world.py --scenes 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from artemis.core.config import FeatureConfig
from artemis.core.features import lidar_bev, stitch_cameras
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_log, register_split, write_all_maps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scenes", type=int, default=3)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "world.json")
    args = p.parse_args()
    cfg = WorldConfig()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        per_log = []
        for i in range(args.scenes):
            t0 = time.perf_counter()
            s = generate_log(root, "bench", args.seed, i, cfg)
            per_log.append(
                {"layout": s["layout"], "frames": s["frames"], "seconds": time.perf_counter() - t0}
            )
        t0 = time.perf_counter()
        write_all_maps(root, register_split(root, "bench", args.seed, args.scenes, cfg))
        maps_s = time.perf_counter() - t0
        loader = SceneLoader(
            root, "bench", SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)
        )
        fc = FeatureConfig()
        load, feat = [], []
        for tok in loader.tokens:
            t0 = time.perf_counter()
            scene = loader.get_scene(tok)
            imgs = {
                n: scene.camera_image(scene.current_index, n.upper()) for n in fc.camera.cameras
            }
            pts = scene.lidar_points(scene.current_index)
            t1 = time.perf_counter()
            stitch_cameras(imgs, fc.camera)
            lidar_bev(pts.T, fc.lidar)
            feat.append(time.perf_counter() - t1)
            load.append(t1 - t0)
        frames = sum(r["frames"] for r in per_log)
        gen_s = sum(r["seconds"] for r in per_log)
        result = {
            "what": "synthetic world generation (1 worker) and torch-free feature building",
            "image_size": [cfg.sensors.image_width, cfg.sensors.image_height],
            "rendered_cameras": list(cfg.sensors.rendered_cameras),
            "lidar_rays": cfg.sensors.lidar_rings * cfg.sensors.lidar_azimuth_steps,
            "logs": per_log,
            "frames": frames,
            "generation_s_per_log_mean": gen_s / len(per_log),
            "generation_ms_per_frame": 1000 * gen_s / frames,
            "maps_write_s": maps_s,
            "tokens": len(loader.tokens),
            "scene_load_ms_per_token": 1000 * float(np.mean(load)),
            "features_ms_per_token": 1000 * float(np.mean(feat)),
            "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version()},
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
