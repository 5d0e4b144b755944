"""Write ``examples/scene``: one synthetic test scene as plain files, for the README and the demo.

The scene is a frame of log 0 of the synthetic ``test`` split with seed 2 (the split the demo
bundle is evaluated on, never trained on): a right turn at a 4-way junction with traffic. The
folder holds what a client sends (the three front cameras, the merged LiDAR sweep, the ego
state) and, for comparison, what the human driver did next.

    .venv/bin/python scripts/make_example_scene.py [--out examples/scene]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from artemis.core.config import CAMERA_NAMES, DRIVING_COMMANDS, FeatureConfig
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_log
from artemis.world.targets import trajectory_target

ROOT = Path(__file__).resolve().parents[1]
SPLIT, SEED, LOG_INDEX, TOKEN = "test", 2, 0, "630b29cab287dedd"
CAMERAS = tuple(name.upper() for name in CAMERA_NAMES)  # the file names: CAM_L0.jpg, ...


def write_scene(out: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        generate_log(data, SPLIT, SEED, LOG_INDEX, WorldConfig())
        scene = SceneLoader(
            data, SPLIT, SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)
        ).get_scene(TOKEN)
        cur = scene.current_index
        out.mkdir(parents=True, exist_ok=True)
        for name in CAMERAS:
            shutil.copy(scene.camera_path(cur, name), out / f"{name}.jpg")
        shutil.copy(scene.lidar_path(cur), out / "lidar.pcd")
        velocity, acceleration, command = scene.ego_status()
        human = trajectory_target(scene, FeatureConfig())
        info = {
            "ego": {
                "velocity": [float(v) for v in velocity],  # as logged: the same request
                "acceleration": [float(a) for a in acceleration],  # as --scene TOKEN sends
                "driving_command": DRIVING_COMMANDS[int(np.argmax(command))],
            },
            "human_trajectory": np.round(human.astype(np.float64), 4).tolist(),
            "source": {
                "generator": "artemis world (synthetic NAVSIM format)",
                "split": SPLIT,
                "seed": SEED,
                "log_index": LOG_INDEX,
                "log": scene.log_name,
                "token": TOKEN,
            },
        }
    (out / "scene.json").write_text(json.dumps(info, indent=1) + "\n")
    return info


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "scene")
    args = parser.parse_args()
    info = write_scene(args.out)
    print(f"wrote {args.out}: token {TOKEN}, ego {info['ego']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
