"""Planned trajectories: validation and conversion to the simulator's 10 Hz reference states."""

from __future__ import annotations

from typing import Any

import numpy as np

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.simulation import interpolate_poses, poses_to_states
from artemis.world.scoring.states import HEADING, X, Y, to_global


class TrajectoryError(ValueError):
    """A planned trajectory has the wrong shape or non-finite values."""


def check_poses(poses: Any, config: ScoringConfig, what: str = "trajectory") -> np.ndarray:
    """``poses`` as a float [trajectory_poses, 3] array; raises naming ``what`` if it is not one."""
    try:
        arr = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what}: not a numeric [N, 3] array ({exc})") from None
    n = config.trajectory_poses
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise TrajectoryError(
            f"{what}: expected {n} poses of [x, y, heading], got shape {arr.shape}"
        )
    if arr.shape[0] != n:
        raise TrajectoryError(f"{what}: expected {n} poses, got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        bad = sorted({int(i) for i in np.argwhere(~np.isfinite(arr))[:, 0]})
        raise TrajectoryError(f"{what}: non-finite values in pose(s) {bad}")
    return arr


def reference_states(
    initial_state: np.ndarray, local_poses: np.ndarray, config: ScoringConfig
) -> np.ndarray:
    """Planner poses (local, 0.5 s apart) -> [41, 11] reference states at 10 Hz from t0.

    As the devkit: the true initial pose is prepended, the poses are made global and
    interpolated linearly (heading unwrapped); velocities are left 0 (only poses drive the LQR).
    """
    n = len(local_poses)
    times = np.arange(n + 1) * config.trajectory_interval
    origin = initial_state[[X, Y, HEADING]]
    poses = np.concatenate([origin[None], to_global(origin, local_poses)])
    query = np.arange(config.simulation.num_poses + 1) * config.simulation.interval_length
    return poses_to_states(interpolate_poses(times, poses, query))
