"""A request's decoded payload → model inputs, through ``artemis.core.features`` (the
training code), with the client's errors as 422.

One thin adapter so the service builds features with exactly the functions and the
preprocessing config (from the bundle manifest) that the training cache used. A payload the
core code refuses (e.g. cameras of different sizes) is the client's error: 422 naming it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from artemis.core import features
from artemis.core.config import DRIVING_COMMANDS, FeatureConfig
from artemis.service.errors import ApiError


def command_one_hot(command: str) -> np.ndarray:
    """Driving command name → one-hot (left, straight, right, unknown) as NAVSIM orders it."""
    if command not in DRIVING_COMMANDS:
        raise ApiError(
            422,
            "validation_error",
            f"ego.driving_command: {command!r} is not one of {list(DRIVING_COMMANDS)}",
        )
    one_hot = np.zeros(len(DRIVING_COMMANDS), dtype=np.float32)
    one_hot[DRIVING_COMMANDS.index(command)] = 1.0
    return one_hot


def status_features(
    velocity: Sequence[float], acceleration: Sequence[float], command: str
) -> np.ndarray:
    """Ego status [8] float32 (:func:`artemis.core.features.ego_status`)."""
    # The schema bounds the ego state; this catches what float32 cannot hold all the same
    # (a value beyond ±3.4e38 becomes inf), so it is a 422, never a 500.
    with np.errstate(over="ignore"):
        velocity32 = np.asarray(velocity, dtype=np.float64).astype(np.float32)
        acceleration32 = np.asarray(acceleration, dtype=np.float64).astype(np.float32)
    try:
        return features.ego_status(velocity32, acceleration32, command_one_hot(command))
    except ValueError as exc:
        raise ApiError(422, "validation_error", f"ego: {exc} (after the float32 cast)") from None


def camera_features(images: Mapping[str, np.ndarray], config: FeatureConfig) -> np.ndarray:
    """The stitched camera input [3, H, W] float32."""
    try:
        return features.stitch_cameras(dict(images), config.camera)
    except ValueError as exc:
        raise ApiError(422, "invalid_image", f"cameras: {exc}") from None


def lidar_features(
    points: np.ndarray, config: FeatureConfig, field: str = "lidar.points"
) -> np.ndarray:
    """The LiDAR BEV histogram [C, H, W] float32."""
    try:
        return features.lidar_bev(points, config.lidar)
    except ValueError as exc:
        raise ApiError(422, "invalid_lidar", f"{field}: {exc}") from None
