"""Planned trajectories: validation and conversion to the simulator's 10 Hz reference states."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import interp1d

from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.simulation import poses_to_states
from artemis.world.scoring.states import HEADING, X, Y, principal_value

# A pose farther than this from the ego (x or y, ego frame) is refused: no 4 s plan gets there,
# and from ~1e10 m on the tracker's least-squares fit is decided by rounding (the devkit's and
# ours then disagree; up to 1e6 m they agree to the bit).
MAX_POSE_M = 1.0e4


class TrajectoryError(ValueError):
    """A planned trajectory has the wrong shape, non-finite or out-of-range values."""


def check_poses(poses: Any, config: ScoringConfig, what: str = "trajectory") -> np.ndarray:
    """``poses`` as a float [trajectory_poses, 3] array of finite values, x and y within
    :data:`MAX_POSE_M` of the ego; raises naming ``what`` if it is not one."""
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
    far = np.abs(arr[:, :2]) > MAX_POSE_M
    if far.any():
        bad = sorted({int(i) for i in np.argwhere(far)[:, 0]})
        raise TrajectoryError(
            f"{what}: pose(s) {bad} out of range: x or y beyond {MAX_POSE_M:g} m of the ego"
        )
    return arr


def devkit_sample_times(start_time_s: float, config: ScoringConfig) -> np.ndarray:
    """The devkit's 10 Hz sample times in integer microseconds from ``start_time_s`` (t0).

    ``get_trajectory_as_array`` truncates ``(t0 + j·Δt)·1e6`` to an int, so with a real
    timestamp a sample can fall 1 µs before the grid; the reference then sits v·1 µs short.
    """
    sim = config.simulation
    times = np.arange(0.0, sim.horizon_s + sim.interval_length, sim.interval_length)
    return np.array([int(t * 1e6) for t in (times + start_time_s).tolist()], dtype=np.float64)


def sample_poses(knots_us: np.ndarray, poses: np.ndarray, query_us: np.ndarray) -> np.ndarray:
    """[N, 3] poses stamped ``knots_us`` sampled at ``query_us`` (clipped to the knots) as nuPlan's
    InterpolatedTrajectory does: linear x, y and unwrapped heading (scipy's interp1d)."""
    query = np.clip(query_us, knots_us[0], knots_us[-1])
    xy = interp1d(knots_us, poses[:, :2], axis=0)(query)
    heading = principal_value(interp1d(knots_us, np.unwrap(poses[:, 2]), axis=0)(query))
    return np.column_stack([xy, heading])


def devkit_to_global(origin: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Local [N, 3] poses -> global, as nuPlan's ``relative_to_absolute_poses`` computes them:
    3x3 transforms (each pose's cos and sin taken one by one) multiplied with numpy's matmul,
    the heading the arctan2 of the product's rotation, so the bits are the devkit's."""

    def matrix(x: float, y: float, heading: float) -> np.ndarray:
        c, s = np.cos(heading), np.sin(heading)
        return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])

    relative = np.array([matrix(*pose) for pose in np.asarray(local, dtype=np.float64)])
    absolute = matrix(*np.asarray(origin, dtype=np.float64)) @ relative
    return np.column_stack(
        [absolute[:, 0, 2], absolute[:, 1, 2], np.arctan2(absolute[:, 1, 0], absolute[:, 0, 0])]
    )


def reference_states(
    initial_state: np.ndarray,
    local_poses: np.ndarray,
    config: ScoringConfig,
    start_time_s: float = 0.0,
) -> np.ndarray:
    """Planner poses (local, 0.5 s apart) -> [41, 11] reference states at 10 Hz from t0.

    As the devkit: the true initial pose is prepended, the poses are made global
    (:func:`devkit_to_global`), stamped as
    ``transform_trajectory`` does (pose k at ``int((t0 + k·0.5)·1e6)`` µs, t0 the token's
    timestamp ``start_time_s``) and sampled at :func:`devkit_sample_times`; velocities are left
    0 (only poses drive the LQR).
    """
    origin = initial_state[[X, Y, HEADING]]
    poses = np.concatenate([origin[None], devkit_to_global(origin, local_poses)])
    step = config.trajectory_interval
    offsets = np.arange(0.0, len(local_poses) * step, step) + step
    start_us = round(start_time_s * 1e6)
    knots = [start_us] + [int(t * 1e6) for t in (offsets + start_time_s).tolist()]
    query = devkit_sample_times(start_time_s, config)
    return poses_to_states(sample_poses(np.array(knots, dtype=np.float64), poses, query))


def pdm_reference_states(
    pdm_poses: np.ndarray, config: ScoringConfig, start_time_s: float = 0.0
) -> np.ndarray:
    """PDM-Closed's 10 Hz global poses (stamped t0 + k·100 000 µs, as its proposals are) ->
    [41, 11] reference states at :func:`devkit_sample_times`."""
    step_us = int(config.simulation.interval_length * 1e6)
    knots = round(start_time_s * 1e6) + step_us * np.arange(len(pdm_poses), dtype=np.float64)
    query = devkit_sample_times(start_time_s, config)
    return poses_to_states(sample_poses(knots, pdm_poses, query))
