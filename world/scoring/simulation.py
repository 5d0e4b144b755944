"""Trajectory resampling to 10 Hz, the batch LQR tracker and the kinematic bicycle model.

A re-implementation of the devkit's PDMSimulator: velocity and curvature profiles are fitted
from the reference poses by regularised least squares, one-step LQR problems give the
acceleration and steering-rate commands, and a rear-axle kinematic bicycle with first-order
actuator lags integrates them (Euler). Lateral velocity and acceleration are always 0.
"""

from __future__ import annotations

import numpy as np

from artemis.world.scoring.config import SimulationConfig, VehicleConfig
from artemis.world.scoring.states import (
    AX,
    AY,
    HEADING,
    STATE_SIZE,
    STEER,
    STEER_RATE,
    VX,
    VY,
    YAW_ACCEL,
    YAW_RATE,
    X,
    Y,
    normalize_angle,
    principal_value,
)


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear x/y and unwrapped-angle heading interpolation (nuPlan InterpolatedTrajectory).

    Query times outside the trajectory are clipped to its ends, as the devkit does.
    """
    query = np.clip(query, times[0], times[-1])
    out = np.empty((len(query), 3), dtype=np.float64)
    out[:, 0] = np.interp(query, times, poses[:, 0])
    out[:, 1] = np.interp(query, times, poses[:, 1])
    out[:, 2] = principal_value(np.interp(query, times, np.unwrap(poses[:, 2])))
    return out


def _profile(initial: np.ndarray, derivatives: np.ndarray, dt: float) -> np.ndarray:
    cumsum = np.cumsum(derivatives * dt, axis=-1)
    return initial[..., None] + np.pad(cumsum, [(0, 0), (1, 0)], mode="constant")


def _banded_difference(rows: int) -> np.ndarray:
    """The devkit's jerk-penalty matrix, built by two overlapping *assignments*.

    The second assignment overwrites most of the +1 band, leaving -I plus a single +1 in the
    last column. NAVSIM's batch tracker does this (nuPlan's scalar one builds the true
    difference matrix); it is kept because the official scores depend on it.
    """
    band = np.zeros((rows, rows + 1), dtype=np.float64)
    eye = np.eye(rows, dtype=np.float64)
    band[:, 1:] = eye
    band[:, :-1] = -eye
    return band


def fit_velocity_curvature(
    poses: np.ndarray, config: SimulationConfig
) -> tuple[np.ndarray, np.ndarray]:
    """[B, N, 3] poses -> velocity profile [B, N-1] and curvature profile [B, N-1]."""
    dt = config.interval_length
    diffs = np.diff(poses, axis=1)
    xy = diffs[..., :2]
    dheading = normalize_angle(diffs[..., 2])
    batch, m = xy.shape[0], xy.shape[1]

    y = xy.reshape(batch, -1)
    column = np.zeros(y.shape, dtype=np.float64)
    column[:, 0::2] = np.cos(poses[:, :-1, 2])
    column[:, 1::2] = np.sin(poses[:, :-1, 2])
    a = np.repeat(column[..., None] * dt**2, m, axis=2)
    a[..., 0] = column * dt
    upper = np.repeat(np.triu(np.ones((m, m), dtype=bool), k=1), 2, axis=0)
    a[:, upper] = 0.0
    band = _banded_difference(m - 2)
    r = np.block([np.zeros((len(band), 1)), band])
    a_t = np.transpose(a, (0, 2, 1))
    lhs = a_t @ a + config.jerk_penalty * (r.T @ r)[None]
    x = np.einsum("bij,bj->bi", np.linalg.pinv(lhs) @ a_t, y)
    velocity = _profile(x[:, 0], x[:, 1:], dt)

    a2 = np.repeat(np.tri(m, dtype=np.float64)[None], batch, axis=0)
    a2[:, :, 0] = velocity * dt
    a2[:, 1:, 1:] *= (velocity * dt**2)[:, None, 1:].transpose(0, 2, 1)
    q = config.curvature_rate_penalty * np.eye(m)
    q[0, 0] = config.initial_curvature_penalty
    a2_t = a2.transpose(0, 2, 1)
    x2 = np.einsum("bij,bj->bi", np.linalg.pinv(a2_t @ a2 + q) @ a2_t, dheading)
    curvature = _profile(x2[:, 0], x2[:, 1:], dt)
    return velocity, curvature


class LQRTracker:
    """Batch LQR tracker: longitudinal (velocity) and lateral (error, heading, steer) LQR."""

    def __init__(self, reference: np.ndarray, config: SimulationConfig, vehicle: VehicleConfig):
        self._reference = reference
        self._cfg = config
        self._wheel_base = vehicle.wheel_base
        self._velocity, self._curvature = fit_velocity_curvature(
            reference[..., [X, Y, HEADING]], config
        )

    def command(self, index: int, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration and steering-rate commands at step ``index`` from current ``states``."""
        config = self._cfg
        horizon, dt = config.tracking_horizon, config.interval_length
        ref = self._reference[:, index]
        dx, dy = states[:, X] - ref[:, X], states[:, Y] - ref[:, Y]
        ref_heading = ref[:, HEADING]
        lateral = -dx * np.sin(ref_heading) + dy * np.cos(ref_heading)
        heading_err = normalize_angle(states[:, HEADING] - ref_heading)
        v0 = states[:, VX]
        lat_state = np.stack([lateral, heading_err, states[:, STEER]], axis=-1)

        n = self._velocity.shape[1]
        ref_idx = min(index + horizon, n - 1)
        v_ref = self._velocity[:, ref_idx]
        curv = np.zeros((len(states), horizon), dtype=np.float64)
        length = ref_idx - index
        curv[:, :length] = self._curvature[:, index:ref_idx]
        if length < horizon:
            curv[:, length:] = self._curvature[:, ref_idx, None]

        accel = np.zeros(len(states))
        steer_rate = np.zeros(len(states))
        stop = (v_ref <= config.stopping_velocity) & (v0 <= config.stopping_velocity)
        accel[stop] = -config.stopping_proportional_gain * (v0[stop] - v_ref[stop])
        go = ~stop
        if go.any():
            b = horizon * dt
            err = v0[go] - v_ref[go]
            accel[go] = (
                -1.0
                / (b * config.q_longitudinal * b + config.r_longitudinal)
                * b
                * config.q_longitudinal
                * err
            )
            vel_profile = _profile(v0[go], np.repeat(accel[go, None], horizon, axis=-1), dt)[
                :, :horizon
            ]
            steer_rate[go] = self._lateral(lat_state[go], vel_profile, curv[go])
        return accel, steer_rate

    def _lateral(self, x0: np.ndarray, vel: np.ndarray, curv: np.ndarray) -> np.ndarray:
        config = self._cfg
        dt, horizon = config.interval_length, config.tracking_horizon
        batch = len(x0)
        eye = np.eye(3)
        in_matrix = np.zeros((3, 1))
        in_matrix[2] = dt
        step = np.tile(eye[None, None], [horizon, batch, 1, 1])
        step[:, :, 0, 1] = vel.T * dt
        step[:, :, 1, 2] = vel.T * dt / self._wheel_base
        affine = np.zeros((horizon, batch, 3))
        affine[:, :, 1] = -vel.T * curv.T * dt
        a = np.tile(eye[None], [batch, 1, 1])
        b = np.zeros((batch, 3, 1))
        g = np.zeros((batch, 3))
        for s_mat, aff in zip(step, affine):
            a = np.einsum("bij,bjk->bik", s_mat, a)
            b = np.einsum("bij,bjk->bik", s_mat, b) + in_matrix
            g = np.einsum("bij,bj->bi", s_mat, g) + aff
        q = np.diag(config.q_lateral)
        err = np.einsum("bij,bj->bi", a, x0) + g
        err[:, 1:] = np.arctan2(np.sin(err[:, 1:]), np.cos(err[:, 1:]))
        bt_q = np.einsum("bij,jk->bik", b.transpose(0, 2, 1), q)
        inv = -1.0 / (np.einsum("bij,bji->bi", bt_q, b) + config.r_lateral)
        tail = np.einsum("bij,bj->bi", bt_q, err)
        return (inv * tail)[:, 0]


def propagate_bicycle(
    states: np.ndarray,
    accel_cmd: np.ndarray,
    steer_rate_cmd: np.ndarray,
    config: SimulationConfig,
    vehicle: VehicleConfig,
) -> np.ndarray:
    """One Euler step of the rear-axle kinematic bicycle with first-order actuator lags."""
    dt = config.interval_length
    accel, steer = states[:, AX], states[:, STEER]
    ideal_steer = dt * steer_rate_cmd + steer
    new_accel = dt / (dt + config.accel_time_constant) * (accel_cmd - accel) + accel
    new_steer = dt / (dt + config.steering_angle_time_constant) * (ideal_steer - steer) + steer
    new_steer_rate = (new_steer - steer) / dt

    v = states[:, VX]
    out = states.copy()
    out[:, X] = states[:, X] + v * np.cos(states[:, HEADING]) * dt
    out[:, Y] = states[:, Y] + v * np.sin(states[:, HEADING]) * dt
    out[:, HEADING] = principal_value(
        states[:, HEADING] + v * np.tan(steer) / vehicle.wheel_base * dt
    )
    out[:, VX] = v + new_accel * dt
    out[:, VY] = 0.0
    out[:, STEER] = np.clip(
        steer + new_steer_rate * dt, -config.max_steering_angle, config.max_steering_angle
    )
    out[:, YAW_RATE] = out[:, VX] * np.tan(out[:, STEER]) / vehicle.wheel_base
    out[:, AX] = new_accel
    out[:, AY] = 0.0
    out[:, YAW_ACCEL] = (out[:, YAW_RATE] - states[:, YAW_RATE]) / dt
    out[:, STEER_RATE] = new_steer_rate
    return out


def simulate(
    reference: np.ndarray,
    initial_state: np.ndarray,
    config: SimulationConfig,
    vehicle: VehicleConfig,
) -> np.ndarray:
    """Track [B, num_poses+1, 11] reference states from ``initial_state`` [11] -> simulated."""
    if reference.ndim != 3 or reference.shape[1] != config.num_poses + 1:
        raise ValueError(
            f"reference must be [B, {config.num_poses + 1}, {STATE_SIZE}], got {reference.shape}"
        )
    tracker = LQRTracker(reference, config, vehicle)
    out = np.zeros_like(reference)
    out[:, 0] = initial_state
    for t in range(1, config.num_poses + 1):
        accel, steer_rate = tracker.command(t - 1, out[:, t - 1])
        out[:, t] = propagate_bicycle(out[:, t - 1], accel, steer_rate, config, vehicle)
    return out


def poses_to_states(poses: np.ndarray) -> np.ndarray:
    """[..., 3] poses -> [..., 11] states with zero dynamics (only poses drive the LQR)."""
    states = np.zeros((*poses.shape[:-1], STATE_SIZE), dtype=np.float64)
    states[..., [X, Y, HEADING]] = poses
    return states
