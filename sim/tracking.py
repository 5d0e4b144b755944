"""A plan in force, tracked as nuPlan's closed loop does: the 8 planned poses (0.5 s apart, in
the ego frame of the instant they were asked for) resampled to the 10 Hz reference the scorer's
LQR tracker follows, one bicycle step at a time (``world/scoring/simulation.py``, the one
tracker and bicycle of the project)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artemis.world.scoring.config import SimulationConfig, VehicleConfig
from artemis.world.scoring.simulation import (
    LQRTracker,
    interpolate_poses,
    poses_to_states,
    propagate_bicycle,
)
from artemis.world.scoring.states import HEADING, X, Y, to_global

PLAN_INTERVAL_S = 0.5  # NAVSIM's 8 poses over 4 s
MIN_TRAVEL_M = 0.05  # below this between poses, a pose keeps its own heading
#: How a plan's headings reach the tracker: ``planned`` as the planner gave them; ``path`` each
#: the direction of travel along the plan's own positions, as in a driven log. The LQR tracker
#: steers by the headings (its curvature feedforward and its heading error), so a plan whose
#: positions curve back to the lane while its headings face along it is followed late.
PLAN_HEADINGS = ("planned", "path")


def headings_along_path(poses: np.ndarray) -> np.ndarray:
    """[N, 3] poses (ego frame, the ego at the origin) with each heading the direction from the
    pose before to the pose after (the origin before the first; the last step after the last);
    poses that barely move keep their own."""
    out = np.asarray(poses, dtype=np.float64).copy()
    xy = out[:, :2]
    previous = np.vstack([np.zeros((1, 2)), xy[:-1]])
    following = np.vstack([xy[1:], 2 * xy[-1:] - xy[-2:-1]])
    step = following - previous
    moving = np.linalg.norm(xy - previous, axis=1) >= MIN_TRAVEL_M
    out[moving, 2] = np.arctan2(step[moving, 1], step[moving, 0])
    return out


@dataclass
class ActivePlan:
    """A plan asked for at ``t_request`` from the ego pose ``origin`` (global)."""

    t_request: float
    origin: np.ndarray  # [3] global rear-axle pose when it was asked for
    poses: np.ndarray  # [8, 3] ego frame of ``origin``
    tracker: LQRTracker
    reference: np.ndarray  # [1, num_poses + 1, 11] global, 10 Hz from t_request

    def index_at(self, t: float, config: SimulationConfig) -> int:
        """The reference step of time ``t``: held at the last one once the plan runs out."""
        step = round((t - self.t_request) / config.interval_length)
        return int(np.clip(step, 0, config.num_poses - 1))


def reference_states(origin: np.ndarray, poses: np.ndarray, config: SimulationConfig) -> np.ndarray:
    """[1, num_poses + 1, 11]: ``origin`` then the plan, global, resampled at 10 Hz (linear in
    x, y and unwrapped heading, clipped at the plan's end, as the devkit interpolates)."""
    times = np.arange(len(poses) + 1) * PLAN_INTERVAL_S
    knots = np.vstack([origin[None], to_global(origin, poses)])
    query = np.arange(config.num_poses + 1) * config.interval_length
    return poses_to_states(interpolate_poses(times, knots, query))[None]


def activate(
    t_request: float,
    origin: np.ndarray,
    poses: np.ndarray,
    config: SimulationConfig,
    vehicle: VehicleConfig,
) -> ActivePlan:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (8, 3) or not np.isfinite(poses).all():
        raise ValueError(f"a plan is 8 finite [x, y, heading] poses, got shape {poses.shape}")
    origin = np.asarray(origin, dtype=np.float64)[[X, Y, HEADING]]
    reference = reference_states(origin, poses, config)
    return ActivePlan(t_request, origin, poses, LQRTracker(reference, config, vehicle), reference)


def track_step(
    plan: ActivePlan,
    t: float,
    state: np.ndarray,
    config: SimulationConfig,
    vehicle: VehicleConfig,
) -> np.ndarray:
    """The ego state [11] one interval after ``t``, tracking ``plan`` from ``state``."""
    states = np.asarray(state, dtype=np.float64)[None]
    accel, steer_rate = plan.tracker.command(plan.index_at(t, config), states)
    return propagate_bicycle(states, accel, steer_rate, config, vehicle)[0]
