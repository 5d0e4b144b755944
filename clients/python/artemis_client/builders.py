"""Build a ``/plan`` request from numpy arrays, PIL images, image files, LiDAR arrays or ``.pcd``
files, or straight from a NAVSIM-format scene token on disk."""

from __future__ import annotations

import base64
import io
import json
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from artemis_client.models import DrivingCommand, EgoIn, LidarIn, OptionsIn, PlanRequest
from artemis_client.pcd import read_pcd

#: The cameras a plan request carries (NAVSIM's three front cameras), left to right.
CAMERAS = ("cam_l0", "cam_f0", "cam_r0")
IMAGE_FORMATS = ("JPEG", "PNG")  # what the service decodes
COMMANDS: tuple[DrivingCommand, ...] = ("left", "straight", "right", "unknown")


def encode_image(image: Any, fmt: str = "JPEG", quality: int = 95) -> str:
    """Base64 of an image given as encoded bytes, a file path, a PIL image or an HxWx3 uint8 array.

    Arrays and PIL images are encoded as ``fmt``: JPEG at ``quality`` (small, lossy) or PNG
    (lossless, at zlib level 1: the server then sees exactly the pixels given). Bytes and files
    are sent as they are.
    """
    if isinstance(image, bytes | bytearray):
        return base64.b64encode(bytes(image)).decode("ascii")
    if isinstance(image, str | Path):
        return base64.b64encode(Path(image).read_bytes()).decode("ascii")
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise ImportError("encoding arrays/PIL images needs pillow: pip install pillow") from exc
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"camera arrays must be HxWx3 uint8, got {image.shape} {image.dtype}")
        image = Image.fromarray(image)
    buffer = io.BytesIO()
    fmt = fmt.upper()
    if fmt not in IMAGE_FORMATS:
        raise ValueError(f"image format {fmt!r} is not one of {IMAGE_FORMATS}")
    options = {"quality": quality} if fmt == "JPEG" else {"compress_level": 1}
    image.convert("RGB").save(buffer, format=fmt, **options)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def encode_lidar(points: np.ndarray | str | Path) -> LidarIn:
    """LiDAR as [N, C] (x y z first, ego frame) or a ``.pcd`` path → the request's lidar field."""
    array = read_pcd(points) if isinstance(points, str | Path) else np.asarray(points)
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"LiDAR points must be [N, C>=3], got shape {array.shape}")
    array = np.ascontiguousarray(array, dtype="<f4")
    return LidarIn(
        points=base64.b64encode(array.tobytes()).decode("ascii"), num_fields=int(array.shape[1])
    )


class PlanRequestBuilder:
    """Fluent builder: ``PlanRequestBuilder().ego(...).camera(...).lidar(...).build()``."""

    def __init__(self) -> None:
        self._ego: EgoIn | None = None
        self._cameras: dict[str, str] = {}
        self._lidar: LidarIn | None = None
        self._options = OptionsIn()

    def ego(self, velocity: Any, acceleration: Any, command: str | int | Any) -> PlanRequestBuilder:
        self._ego = EgoIn(
            velocity=tuple(map(float, velocity)),
            acceleration=tuple(map(float, acceleration)),
            driving_command=command_name(command),
        )
        return self

    def camera(self, name: str, image: Any, fmt: str = "JPEG") -> PlanRequestBuilder:
        """One camera; ``fmt`` (JPEG or PNG) encodes arrays and PIL images (see encode_image)."""
        self._cameras[name] = encode_image(image, fmt)
        return self

    def cameras(self, images: Mapping[str, Any], fmt: str = "JPEG") -> PlanRequestBuilder:
        for name, image in images.items():
            self.camera(name, image, fmt)
        return self

    def lidar(self, points: np.ndarray | str | Path) -> PlanRequestBuilder:
        self._lidar = encode_lidar(points)
        return self

    def options(
        self,
        *,
        proposals: bool = False,
        samples: int = 0,
        seed: int | None = None,
        perception: bool = False,
    ) -> PlanRequestBuilder:
        """``proposals``: one plan per private expert; ``samples``/``seed``: seeded stochastic
        plans; ``perception``: also answer the predicted BEV semantic map and agent boxes."""
        self._options = OptionsIn(
            proposals=proposals, samples=samples, seed=seed, perception=perception
        )
        return self

    def build(self) -> PlanRequest:
        missing = [n for n, v in (("ego", self._ego), ("lidar", self._lidar)) if v is None]
        missing += [f"camera {c}" for c in CAMERAS if c not in self._cameras]
        if missing:
            raise ValueError(f"plan request is missing: {', '.join(missing)}")
        return PlanRequest(
            ego=self._ego, cameras=self._cameras, lidar=self._lidar, options=self._options
        )


def command_name(command: str | int | Any) -> DrivingCommand:
    """A driving command from its name, its index, or a 4-d one-hot (left, straight, right, unknown)."""
    if isinstance(command, str):
        if command not in COMMANDS:
            raise ValueError(f"unknown driving command {command!r}; expected one of {COMMANDS}")
        return command  # type: ignore[return-value]
    array = np.asarray(command)
    index = int(array) if array.ndim == 0 else int(np.argmax(array))
    return COMMANDS[index]


class TokenNotFoundError(LookupError):
    """No frame of the split has this token; the message says how to list the tokens."""


def request_from_scene(data_root: str | Path, split: str, token: str) -> PlanRequestBuilder:
    """A builder filled from the frame ``token`` of a NAVSIM-format split on disk."""
    root = Path(data_root)
    logs = sorted((root / "navsim_logs" / split).glob("*.pkl"))
    if not logs:
        raise FileNotFoundError(f"no logs in {root / 'navsim_logs' / split}")
    for log in logs:
        with log.open("rb") as handle:
            frames: list[dict[str, Any]] = pickle.load(handle)
        frame = next((f for f in frames if f.get("token") == token), None)
        if frame is not None:
            break
    else:
        raise TokenNotFoundError(
            f"token {token} is not a frame of split {split!r} under {root} "
            f"(list them with: artemis world tokens --data {root} --split {split})"
        )
    blobs = root / "sensor_blobs" / split
    velocity, acceleration = frame["ego_dynamic_state"][:2], frame["ego_dynamic_state"][2:4]
    builder = PlanRequestBuilder().ego(velocity, acceleration, frame["driving_command"])
    for name in CAMERAS:
        builder.camera(name, blobs / frame["cams"][name.upper()]["data_path"])
    return builder.lidar(blobs / frame["lidar_path"])


SCENE_FILE = "scene.json"


def request_from_folder(folder: str | Path) -> PlanRequestBuilder:
    """A builder filled from a scene folder: ``CAM_L0.jpg``, ``CAM_F0.jpg``, ``CAM_R0.jpg``,
    ``lidar.pcd`` and ``scene.json`` with the ego state (``{"ego": {"velocity": [vx, vy],
    "acceleration": [ax, ay], "driving_command": ...}}``), as ``examples/scene`` ships one."""
    folder = Path(folder)
    path = folder / SCENE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: a scene folder needs {SCENE_FILE} with the ego state")
    try:
        ego = json.loads(path.read_text())["ego"]
        builder = PlanRequestBuilder().ego(
            ego["velocity"], ego["acceleration"], ego["driving_command"]
        )
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no valid ego state ({type(exc).__name__}: {exc})") from exc
    for name in CAMERAS:
        image = folder / f"{name.upper()}.jpg"
        if not image.is_file():
            raise FileNotFoundError(f"{image}: camera image of the scene folder not found")
        builder.camera(name, image)
    return builder.lidar(folder / "lidar.pcd")
