"""One demo checkpoint (random, perturbed weights) exported through ``artemis export``.

The checkpoint and its bundle are cached under pytest's cache directory, keyed by a digest of
every source the export depends on (and the torch / onnx / onnxruntime versions), so a fresh
checkout (CI) runs the real CLI export once and later local sessions reuse it; the export
takes a minute or more on 2 shared cores.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from export_helpers import EXPORT_SCORES, perturbed_model

from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig, demo_config

ROOT = Path(__file__).resolve().parents[2]
SOURCE_GLOBS = (
    "model/*.py",
    "export/*.py",
    "core/*.py",
    "service/runtime.py",
    "service/sessions.py",
    "service/loaded_bundle.py",
    "tests/export/conftest.py",
    "tests/export_helpers.py",
)
CHECKPOINT_SEED = 7
SCENE_SEED = 3
SCENES = 4


def write_checkpoint(path: Path, config: ArtemisConfig) -> None:
    from artemis.model.checkpoint import save_checkpoint

    save_checkpoint(
        path,
        model=perturbed_model(config),
        config=config,
        optimizer=None,
        scheduler=None,
        step=0,
        stage="end_to_end",
        data_position={},
        rng=[],
        seed=CHECKPOINT_SEED,
    )


def _source_key() -> str:
    import onnx
    import onnxruntime

    digest = hashlib.sha256(
        f"{torch.__version__}{onnx.__version__}{onnxruntime.__version__}".encode()
    )
    for pattern in SOURCE_GLOBS:
        for path in sorted(ROOT.glob(pattern)):
            digest.update(str(path.relative_to(ROOT)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _export_demo(target: Path) -> None:
    from artemis.export.cli import main as export_main

    target.mkdir(parents=True)
    checkpoint = target / "demo.pt"
    write_checkpoint(checkpoint, demo_config())
    scores = target / "scores.json"
    scores.write_text(json.dumps(EXPORT_SCORES))
    args = ["--checkpoint", str(checkpoint), "--out", str(target / "bundle")]
    assert export_main([*args, "--data", "random weights", "--scores", str(scores)]) == 0


@pytest.fixture(scope="session")
def checkpoint_seed() -> int:
    return CHECKPOINT_SEED


@pytest.fixture(scope="session")
def exported(request: pytest.FixtureRequest) -> Path:
    """The folder holding ``demo.pt`` and the ``bundle`` the CLI exported from it."""
    torch.set_num_threads(1)
    cache = Path(request.config.cache.mkdir("artemis-export-demo"))
    target = cache / _source_key()
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (target / "bundle" / "manifest.json").is_file():
            for stale in cache.iterdir():
                if stale.is_dir():
                    shutil.rmtree(stale)
            _export_demo(target)
    return target


@pytest.fixture(scope="session")
def demo_checkpoint(exported: Path) -> Path:
    return exported / "demo.pt"


@pytest.fixture(scope="session")
def demo_bundle(exported: Path) -> Path:
    return exported / "bundle"


@pytest.fixture(scope="session")
def demo_model(demo_checkpoint: Path) -> ArtemisModel:
    from artemis.export.build import model_from_checkpoint, read_checkpoint

    return model_from_checkpoint(read_checkpoint(demo_checkpoint), demo_checkpoint)


@pytest.fixture(scope="session")
def synthetic_features(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features of SCENES consecutive scenes of one tiny synthetic log (NAVSIM format on
    disk, read back by the scene loader, featurised by ``artemis.core.features``)."""
    from artemis.core import features
    from artemis.world.navsim.scene import SceneFilter, SceneLoader
    from artemis.world.synthetic.config import WorldConfig
    from artemis.world.synthetic.generate import generate_split

    root = tmp_path_factory.mktemp("synthetic")
    world = WorldConfig(frames_per_log=(8, 8))
    sensors = replace(
        world.sensors, image_width=320, image_height=180, lidar_rings=16, lidar_azimuth_steps=360
    )
    list(generate_split(root, "parity", 1, SCENE_SEED, replace(world, sensors=sensors)))
    loader = SceneLoader(root, "parity", SceneFilter(num_future_frames=0, frame_interval=1))
    cfg = demo_config().features
    cameras, lidars, statuses = [], [], []
    for token in loader.tokens[:SCENES]:
        scene = loader.get_scene(token)
        i = scene.current_index
        images = {name: scene.camera_image(i, name) for name in cfg.camera.cameras}
        cameras.append(features.stitch_cameras(images, cfg.camera))
        points = np.asarray(scene.lidar_points(i), dtype=np.float32).T
        lidars.append(features.lidar_bev(points, cfg.lidar))
        statuses.append(features.ego_status(*scene.ego_status()))
    assert len(cameras) == SCENES
    return np.stack(cameras), np.stack(lidars), np.stack(statuses)
