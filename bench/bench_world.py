"""Benchmark of the synthetic world: generation cost per frame, where it goes, the LiDAR it
writes, and feature building.

Side by side in one run, on one core (the process is pinned to CPU 0): the default sensors
(640×360, all 8 cameras), NAVSIM's native size (1920×1080, all 8 cameras) and the three front
cameras at 640×360. For each, the time per frame and its split into camera rendering, JPEG
encoding, LiDAR casting and the rest (simulation, logs), measured by wrapping the writer's
functions. Then the merged point cloud's statistics and the torch-free features per token.
Writes bench/results/world.json.

    .venv/bin/python bench/bench_world.py --scenes 2
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from results_io import emit, machine

from artemis.core.config import CAMERA_NAMES, FeatureConfig
from artemis.core.features import lidar_bev, stitch_cameras
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.synthetic import writer
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_log, register_split, write_all_maps

FRONT = tuple(name.upper() for name in CAMERA_NAMES)
SETTINGS: dict[str, Callable[[WorldConfig], WorldConfig]] = {
    "640x360, 8 cameras (default)": lambda c: c,
    "1920x1080, 8 cameras (NAVSIM native)": lambda c: c.with_image_size(1920, 1080),
    "640x360, 3 front cameras": lambda c: c.with_cameras(FRONT),
}
TIMED = ("render_camera", "encode_jpeg", "cast")
BEV_HALF_M = 32.0


def _timed(name: str, fn: Callable, spent: dict[str, float]) -> Callable:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[name] += time.perf_counter() - t0

    return wrapper


def generation(cfg: WorldConfig, root: Path, seed: int, scenes: int) -> dict[str, Any]:
    spent: dict[str, float] = defaultdict(float)
    originals = {name: getattr(writer, name) for name in TIMED}
    for name, fn in originals.items():
        setattr(writer, name, _timed(name, fn, spent))
    try:
        frames, total = 0, 0.0
        for i in range(scenes):
            t0 = time.perf_counter()
            frames += generate_log(root, "bench", seed, i, cfg)["frames"]
            total += time.perf_counter() - t0
    finally:
        for name, fn in originals.items():
            setattr(writer, name, fn)
    per_frame = {name: 1000 * spent[name] / frames for name in TIMED}
    per_frame["other"] = 1000 * total / frames - sum(per_frame.values())
    jpegs = list((root / "sensor_blobs" / "bench").rglob("*.jpg"))
    return {
        "image_size": [cfg.sensors.image_width, cfg.sensors.image_height],
        "cameras": list(cfg.sensors.rendered_cameras),
        "frames": frames,
        "ms_per_frame": 1000 * total / frames,
        "ms_per_frame_by_part": per_frame,
        "jpeg_kib_mean": float(np.mean([p.stat().st_size for p in jpegs]) / 1024),
        "disk_mib_per_frame": sum(p.stat().st_size for p in jpegs) / frames / 2**20,
    }


def lidar_stats(loader: SceneLoader) -> dict[str, Any]:
    counts, fields, bev_density, ground = [], [], [], []
    for token in loader.tokens:
        scene = loader.get_scene(token)
        points = scene.lidar_points(scene.current_index)
        counts.append(points.shape[1])
        fields.append((points.min(axis=1), points.max(axis=1)))
        inside = (np.abs(points[0]) < BEV_HALF_M) & (np.abs(points[1]) < BEV_HALF_M)
        bev_density.append(inside.sum() / (2 * BEV_HALF_M) ** 2)
        ground.append(float((points[2] <= 0.2).mean()))
    lo = np.min([f[0] for f in fields], axis=0)
    hi = np.max([f[1] for f in fields], axis=0)
    names = ("x", "y", "z", "intensity", "ring", "lidar_info")
    return {
        "points_per_frame": {
            "mean": float(np.mean(counts)),
            "min": int(np.min(counts)),
            "max": int(np.max(counts)),
        },
        "field_ranges": {n: [float(a), float(b)] for n, a, b in zip(names, lo, hi)},
        "points_per_m2_in_bev_square": float(np.mean(bev_density)),
        "ground_share_z_le_0.2": float(np.mean(ground)),
    }


def features(loader: SceneLoader) -> dict[str, float]:
    fc = FeatureConfig()
    load, feat = [], []
    for token in loader.tokens:
        t0 = time.perf_counter()
        scene = loader.get_scene(token)
        images = scene.camera_images(scene.current_index, fc.camera.cameras, fc.camera)
        points = scene.lidar_points(scene.current_index)
        t1 = time.perf_counter()
        stitch_cameras(images, fc.camera)
        lidar_bev(points.T, fc.lidar)
        feat.append(time.perf_counter() - t1)
        load.append(t1 - t0)
    return {
        "scene_load_and_decode_ms_per_token": 1000 * float(np.mean(load)),
        "features_ms_per_token": 1000 * float(np.mean(feat)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=2)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "world.json")
    args = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    result: dict[str, Any] = {
        "what": "synthetic world generation on one core, the LiDAR it writes, features",
        "command": f"python bench/bench_world.py --scenes {args.scenes} --seed {args.seed}",
        "machine": machine(),
        "settings": {},
    }
    base = WorldConfig()
    result["lidar_rays"] = base.sensors.lidar_rings * base.sensors.lidar_azimuth_steps
    for name, make in SETTINGS.items():
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            cfg = make(base)
            entry = generation(cfg, root, args.seed, args.scenes)
            write_all_maps(root, register_split(root, "bench", args.seed, args.scenes, cfg))
            loader = SceneLoader(
                root, "bench", SceneFilter(num_history_frames=4, num_future_frames=10)
            )
            entry |= features(loader)
            if "lidar" not in result:
                result["lidar"] = lidar_stats(loader)
            result["settings"][name] = entry
            print(f"{name}: {entry['ms_per_frame']:.0f} ms per frame", file=sys.stderr)
    emit(result, args.out)


if __name__ == "__main__":
    main()
