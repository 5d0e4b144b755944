"""The current frame of navsim's ``AgentInput`` as plain arrays (no navsim import).

navsim hands an agent 4 frames of history (navtest/navtrain: ``num_history_frames=4``) and loads
each sensor only at the history indices its ``get_sensor_config`` asks for. ARTEMIS, like
navsim's Transfuser, uses the cameras and the LiDAR of the current frame only: the last entry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: History index of the current frame under navsim's default 4 history frames.
CURRENT_FRAME = 3


@dataclass(frozen=True)
class FrameInputs:
    """What a plan needs of one frame, in the ego frame of its rear axle."""

    images: dict[str, np.ndarray]  # lower-case camera name → HxWx3 uint8 RGB
    points: np.ndarray  # LiDAR [N, C] float32, x y z first
    velocity: np.ndarray  # [2] m/s, ego-local
    acceleration: np.ndarray  # [2] m/s², ego-local
    command: np.ndarray  # [4] one-hot: left, straight, right, unknown


def _image(camera: Any, name: str) -> np.ndarray | None:
    image = getattr(camera, "image", None)
    if image is None:
        return None
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"{name}: expected an HxWx3 uint8 RGB image, got {image.shape} {image.dtype}"
        )
    return image


def frame_inputs(agent_input: Any, cameras: Sequence[str]) -> FrameInputs:
    """The current (last) frame of ``agent_input``: the named cameras, the LiDAR, the ego status.

    Raises ``ValueError`` naming what is missing, which happens when the scene loader was not
    built with the agent's ``get_sensor_config()``.
    """
    frame_cameras = agent_input.cameras[-1]
    images: dict[str, np.ndarray] = {}
    missing: list[str] = []
    for name in cameras:
        key = name.lower()
        image = _image(getattr(frame_cameras, key, None), key)
        if image is None:
            missing.append(key)
        else:
            images[key] = image
    lidar = agent_input.lidars[-1].lidar_pc
    if lidar is None:
        missing.append("lidar_pc")
    if missing:
        raise ValueError(
            f"the current frame of the AgentInput has no {', '.join(missing)}: build the "
            "SceneLoader with the agent's get_sensor_config()"
        )
    lidar = np.asarray(lidar, dtype=np.float32)
    if lidar.ndim != 2 or lidar.shape[0] < 3:
        raise ValueError(f"lidar_pc: expected [C>=3, N] (navsim's layout), got {lidar.shape}")
    ego = agent_input.ego_statuses[-1]
    return FrameInputs(
        images=images,
        points=np.ascontiguousarray(lidar.T),
        velocity=np.asarray(ego.ego_velocity, dtype=np.float32).reshape(2),
        acceleration=np.asarray(ego.ego_acceleration, dtype=np.float32).reshape(2),
        command=np.asarray(ego.driving_command, dtype=np.float32).reshape(4),
    )
