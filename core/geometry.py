"""SE(2) helpers shared by the reader, the targets, the scorer and the service (numpy only).

Poses are ``(x, y, heading)`` rows; frames follow nuPlan: x forward, y left, heading
counter-clockwise from the x axis, in radians.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-π, π)."""
    wrapped = (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def yaw_from_quaternion(q: np.ndarray) -> float:
    """Yaw of a ``[w, x, y, z]`` quaternion, equal to the bit to
    ``pyquaternion.Quaternion(*q).yaw_pitch_roll[0]`` (what navsim reads ego headings with): like
    it, a quaternion within 1e-14 of unit length is used as it is, any other one normalised."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape != (4,):
        raise ValueError(f"quaternion must have 4 entries [w, x, y, z], got shape {q.shape}")
    squares = float(np.dot(q, q))
    if not np.isfinite(squares) or squares == 0.0:
        raise ValueError(f"quaternion {q.tolist()} has zero or non-finite norm")
    if abs(1.0 - squares) >= 1e-14:
        q = q / math.sqrt(squares)
    w, x, y, z = q
    return float(np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z)))


def rotation_matrix(heading: float) -> np.ndarray:
    """2×2 rotation by ``heading``."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def _as_poses(poses: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [..., 3] (x, y, heading), got {arr.shape}")
    return arr


def global_to_local_points(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global ``[..., 2]`` points in the frame of the ``origin`` pose."""
    origin = _as_poses(origin, "origin").reshape(3)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 0 or pts.shape[-1] != 2:
        raise ValueError(f"points must have shape [..., 2], got {pts.shape}")
    return (pts - origin[:2]) @ rotation_matrix(origin[2])


def local_to_global_points(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`global_to_local_points`."""
    origin = _as_poses(origin, "origin").reshape(3)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 0 or pts.shape[-1] != 2:
        raise ValueError(f"points must have shape [..., 2], got {pts.shape}")
    return pts @ rotation_matrix(origin[2]).T + origin[:2]


def global_to_local_poses(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Poses ``[..., 3]`` relative to ``origin`` (headings wrapped), as navsim's
    ``convert_absolute_to_relative_se2_array``."""
    poses = _as_poses(poses, "poses")
    origin = _as_poses(origin, "origin").reshape(3)
    out = np.empty_like(poses)
    out[..., :2] = global_to_local_points(poses[..., :2], origin)
    out[..., 2] = wrap_angle(poses[..., 2] - origin[2])
    return out


def local_to_global_poses(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`global_to_local_poses` (headings wrapped)."""
    poses = _as_poses(poses, "poses")
    origin = _as_poses(origin, "origin").reshape(3)
    out = np.empty_like(poses)
    out[..., :2] = local_to_global_points(poses[..., :2], origin)
    out[..., 2] = wrap_angle(poses[..., 2] + origin[2])
    return out


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length, width) -> np.ndarray:
    """Corners ``[N, 4, 2]`` of oriented boxes centred at (x, y): front-left, rear-left,
    rear-right, front-right (the order of nuPlan's ``OrientedBox``)."""
    x, y, heading, length, width = (
        np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, heading, length, width)
    )
    c, s = np.cos(heading), np.sin(heading)
    half_l = np.stack([length / 2.0 * c, length / 2.0 * s], axis=-1)
    half_w = np.stack([-width / 2.0 * s, width / 2.0 * c], axis=-1)
    centre = np.stack([x, y], axis=-1)
    return np.stack(
        [
            centre + half_l + half_w,
            centre - half_l + half_w,
            centre - half_l - half_w,
            centre + half_l - half_w,
        ],
        axis=1,
    )
