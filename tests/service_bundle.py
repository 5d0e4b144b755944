"""Test helpers for the service: a random-weight demo bundle (cached) and sensor payloads.

The bundle is exported once from a seeded random-weight ``demo`` model and cached under
pytest's cache directory, keyed by a digest of the model, export and core sources, so later
sessions reuse it (the export takes minutes on 2 cores). The checkpoint beside it lets
tests compare the service with the PyTorch model.
"""

from __future__ import annotations

import base64
import fcntl
import hashlib
import io
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIRS = ("model", "export", "core")
MODEL_SEED = 0
CAMERAS = ("cam_l0", "cam_f0", "cam_r0")
IMAGE_SIZE = (480, 270)  # NAVSIM's 1920×1080 at 1/4: the crop scales with the image size
LIDAR_FIELDS = 6
COMMAND_TO_EXPERT = {"left": 0, "straight": 1, "right": 2, "unknown": 3}


@dataclass(frozen=True)
class BundleFiles:
    bundle: Path
    checkpoint: Path


def source_key() -> str:
    digest = hashlib.sha256()
    for folder in SOURCE_DIRS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            digest.update(str(path.relative_to(ROOT)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _export(target: Path) -> None:
    import torch

    from artemis.core.manifest import PrecisionSpec, Provenance
    from artemis.export.bundle import write_manifest
    from artemis.export.onnx_export import export_graphs
    from artemis.model.checkpoint import build_model
    from artemis.model.config import demo_config

    torch.set_num_threads(1)
    torch.manual_seed(MODEL_SEED)
    config = demo_config()
    model = build_model(config).eval()
    bundle = target / "bundle"
    export_graphs(model, bundle)
    write_manifest(
        bundle,
        config,
        name="artemis-demo-test",
        version="0.0.0+test",
        command_to_expert=COMMAND_TO_EXPERT,
        precision=PrecisionSpec(),
        provenance=Provenance(seed=MODEL_SEED, data="random weights"),
    )
    torch.save({"config": config.to_dict(), "model": model.state_dict()}, target / "model.pt")


def demo_bundle(cache_root: Path) -> BundleFiles:
    """The cached test bundle, exporting it first when the sources changed."""
    cache_root.mkdir(parents=True, exist_ok=True)
    target = cache_root / source_key()
    with open(cache_root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (target / "model.pt").is_file():
            for stale in cache_root.iterdir():
                if stale.is_dir():
                    shutil.rmtree(stale)
            partial = cache_root / "partial"
            partial.mkdir()
            _export(partial)
            partial.rename(target)
    return BundleFiles(target / "bundle", target / "model.pt")


def load_torch_model(checkpoint: Path) -> Any:
    import torch

    from artemis.model.checkpoint import build_model
    from artemis.model.config import ArtemisConfig

    payload = torch.load(checkpoint, map_location="cpu")
    model = build_model(ArtemisConfig.from_dict(payload["config"]))
    model.load_state_dict(payload["model"])
    return model.eval()


def scene_files(folder: Path, seed: int = 0, points: int = 4000) -> Path:
    """A scene on disk as NAVSIM stores it: one JPEG per camera and a float32 N×6 point file."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    width, height = IMAGE_SIZE
    for i, name in enumerate(CAMERAS):
        yy, xx = np.mgrid[0:height, 0:width]
        base = np.stack([xx * 255 // width, yy * 255 // height, np.full_like(xx, 60 * i)], -1)
        noise = rng.integers(0, 40, base.shape)
        pixels = np.clip(base + noise, 0, 255).astype(np.uint8)
        Image.fromarray(pixels).save(folder / f"{name.upper()}.jpg", quality=90)
    cloud = np.concatenate(
        [
            rng.uniform(-40, 40, (points, 2)),
            rng.uniform(-1, 3, (points, 1)),
            rng.random((points, 3)),
        ],
        axis=1,
    ).astype(np.float32)
    cloud.tofile(folder / "lidar.f32")
    (folder / "ego.json").write_text(
        json.dumps(
            {"velocity": [4.5, 0.1], "acceleration": [0.3, -0.05], "driving_command": "left"}
        )
    )
    return folder


def load_scene(folder: Path) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, Any]]:
    """The scene's decoded RGB images, points [N, 6] and ego state."""
    images = {
        n: np.asarray(Image.open(folder / f"{n.upper()}.jpg").convert("RGB")) for n in CAMERAS
    }
    points = np.fromfile(folder / "lidar.f32", dtype="<f4").reshape(-1, LIDAR_FIELDS)
    return images, points, json.loads((folder / "ego.json").read_text())


def plan_body(folder: Path, **options: Any) -> dict[str, Any]:
    """The POST /plan body of a scene folder: the JPEG files sent as they are."""
    cameras = {
        n: base64.b64encode((folder / f"{n.upper()}.jpg").read_bytes()).decode() for n in CAMERAS
    }
    points = base64.b64encode((folder / "lidar.f32").read_bytes()).decode()
    return {
        "ego": json.loads((folder / "ego.json").read_text()),
        "cameras": cameras,
        "lidar": {"points": points, "num_fields": LIDAR_FIELDS},
        "options": options,
    }


def png_b64(size: tuple[int, int] = IMAGE_SIZE) -> str:
    buffer = io.BytesIO()
    Image.new("RGB", size, (10, 120, 200)).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def offline_plan(bundle: Path, folder: Path, threads: int = 1, **options: Any) -> Any:
    """The offline pipeline for the same scene: core features + PlannerRuntime (no HTTP)."""
    from artemis.core import features
    from artemis.core.config import DRIVING_COMMANDS
    from artemis.service.runtime import PlannerRuntime

    runtime = PlannerRuntime(bundle, intra_op_threads=threads)
    images, points, ego = load_scene(folder)
    cfg = runtime.feature_config
    command = np.eye(len(DRIVING_COMMANDS), dtype=np.float32)[
        DRIVING_COMMANDS.index(ego["driving_command"])
    ]
    camera = features.stitch_cameras(images, cfg.camera)[None]
    lidar = features.lidar_bev(points, cfg.lidar)[None]
    status = features.ego_status(np.array(ego["velocity"]), np.array(ego["acceleration"]), command)[
        None
    ]
    return runtime.plan(camera, lidar, status, **options), (camera, lidar, status)


def poses(items: list[dict[str, float]]) -> np.ndarray:
    return np.array([[p["x"], p["y"], p["heading"]] for p in items])


@pytest.fixture(scope="session")
def bundle_files(request: pytest.FixtureRequest) -> BundleFiles:
    """The cached random-weight demo bundle and its checkpoint."""
    return demo_bundle(Path(request.config.cache.mkdir("artemis-service-bundle")))


@pytest.fixture(scope="session")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scene's camera JPEGs, LiDAR points and ego state on disk."""
    return scene_files(tmp_path_factory.mktemp("scene"))
