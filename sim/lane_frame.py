"""The lane frame of a rollout: where the ego and its plans lie across the lane it should drive.

The reference is the ego's route path (``LiveWorld.route_path``): the centreline of the lane the
world's driver follows, lane changes blended in, traced by the rear axle. A pose's signed
lateral offset (left +) and heading error (pose heading minus the path's, wrapped) are read at
its projection on that path, searched in a window around the previous projection so that a
route that passes near itself (a roundabout, a loop) never jumps to the wrong piece.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artemis.sim.history import PlanRecord
from artemis.world.scoring.states import HEADING, X, Y, to_global
from artemis.world.synthetic import polylines as geo

SEARCH_WINDOW_M = 25.0  # how far along the path a projection may move from the previous one
PLAN_POSE = -1  # the plan's last pose: 4 s ahead


@dataclass(frozen=True)
class LanePoint:
    """One pose in the lane frame: arc length, signed offset [m, left +], heading error [rad]."""

    s: float
    offset_m: float
    heading_error_rad: float


class LaneFrame:
    """Projections onto one route path (see the module docstring)."""

    def __init__(self, path: np.ndarray) -> None:
        path = np.asarray(path, dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
            raise ValueError(f"a lane path is [N >= 2, 2] points, got {path.shape}")
        self.path = path
        self.s_table = geo.arc_length(path)
        self.headings = geo.headings(path)

    def locate(self, pose: np.ndarray, near: float | None = None) -> LanePoint:
        """``pose`` [x, y, heading] (global) in the lane frame, near arc length ``near``."""
        pose = np.asarray(pose, dtype=np.float64)
        s_global, lateral = geo.project_near(
            self.path, self.s_table, pose[:2], near, SEARCH_WINDOW_M
        )
        i = int(
            np.clip(
                np.searchsorted(self.s_table, s_global, side="right") - 1, 0, len(self.path) - 2
            )
        )
        error = float(geo.wrap(pose[2] - self.headings[i]))
        return LanePoint(s_global, lateral, error)

    def locate_states(self, states: np.ndarray) -> list[LanePoint]:
        """Each state [T, 11] (rear axle), projected near the one before."""
        points: list[LanePoint] = []
        for state in np.asarray(states, dtype=np.float64):
            near = points[-1].s if points else None
            points.append(self.locate(state[[X, Y, HEADING]], near))
        return points


def plan_pose_global(origin: np.ndarray, poses: np.ndarray, index: int = PLAN_POSE) -> np.ndarray:
    """The plan's pose ``index`` ([8, 3], ego frame of ``origin`` [x, y, heading]) made global."""
    pose = np.asarray(poses, dtype=np.float64)[index]
    return to_global(np.asarray(origin, dtype=np.float64), pose[None])[0]


def lane_record(
    frame: LaneFrame,
    ego: np.ndarray,
    times: np.ndarray,
    plans: list[PlanRecord],
) -> dict[str, list[float]]:
    """The rollout's lane-frame series for its history's ``meta``: every tick's ego offset and
    heading error, and at every planner call the ego's and the planned 4-second pose's (a plan's
    poses are in the ego frame of the tick it was asked at)."""
    ticks = frame.locate_states(ego)
    out: dict[str, list[float]] = {
        "tick_offset_m": [p.offset_m for p in ticks],
        "tick_heading_error_rad": [p.heading_error_rad for p in ticks],
        "call_t": [],
        "ego_offset_m": [],
        "ego_heading_error_rad": [],
        "plan_offset_m": [],
        "plan_heading_error_rad": [],
    }
    for plan in plans:
        k = int(np.clip(np.searchsorted(times, plan.t_request - 1e-9), 0, len(ticks) - 1))
        here = ticks[k]
        reach = float(np.hypot(*np.asarray(plan.poses, dtype=np.float64)[PLAN_POSE, :2]))
        origin = np.asarray(ego[k], dtype=np.float64)[[X, Y, HEADING]]
        ahead = frame.locate(plan_pose_global(origin, plan.poses), here.s + reach)
        out["call_t"].append(float(plan.t_request))
        out["ego_offset_m"].append(here.offset_m)
        out["ego_heading_error_rad"].append(here.heading_error_rad)
        out["plan_offset_m"].append(ahead.offset_m)
        out["plan_heading_error_rad"].append(ahead.heading_error_rad)
    return out
