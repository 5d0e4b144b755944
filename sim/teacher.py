"""The recovery teacher: PDM-Closed's plan, shaped into a smooth rejoin of its centreline.

PDM-Closed's poses lie on its centreline (or a lateral offset of it) from the first one on,
with the centreline's headings. From an ego displaced by d metres that plan asks the tracker
to jump d sideways within 0.5 s while facing along the lane. The scorer's LQR tracker (nuPlan's)
takes its curvature feedforward from the plan's heading changes and weighs heading error ten
times lateral error, so it closes such a jump slowly: measured here, from 0.86 m right of the
lane centre the tracked ego was still 0.57 m off after 5 s. A student that learns those poses
learns a plan the tracker cannot follow.

:func:`rejoin` keeps PDM-Closed's progress along its centreline (its speed profile, its stops
for agents and lights) and moves each pose sideways by the ego's offset faded out with a
smoothstep over ``rejoin_s``; every heading is the direction of travel, as in a driven log.
On the lane centre the result is PDM-Closed's own plan. The fade time is the teacher's one
knob: ChauffeurNet fits a smooth path back to the route in the same way; the paper is silent.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from artemis.sim.lane_frame import LaneFrame
from artemis.sim.planners import PlanQuery
from artemis.sim.tracking import MIN_TRAVEL_M, headings_along_path

PLAN_INTERVAL_S = 0.5
REJOIN_S = 3.0


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def rejoin(poses: np.ndarray, rejoin_s: float = REJOIN_S) -> np.ndarray:
    """PDM-Closed's [N, 3] plan (ego frame) reshaped into a smooth rejoin (module docstring)."""
    poses = np.asarray(poses, dtype=np.float64)
    if rejoin_s <= 0:
        raise ValueError(f"rejoin_s must be > 0, got {rejoin_s}")
    line = np.vstack([2 * poses[0, :2] - poses[1, :2], poses[:, :2]])
    if np.linalg.norm(line[-1] - line[0]) < MIN_TRAVEL_M:
        return poses.copy()  # standing: nothing to rejoin along
    # behind the first pose the centreline is continued straight back, so the ego projects on it
    back = poses[0, :2] - line[0]
    line[0] = poses[0, :2] - 50.0 * back / max(float(np.linalg.norm(back)), 1e-9)
    offset = LaneFrame(line).locate(np.zeros(3)).offset_m
    times = np.arange(1, len(poses) + 1) * PLAN_INTERVAL_S
    fade = 1.0 - _smoothstep(times / rejoin_s)
    normal = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], axis=1)
    out = poses.copy()
    out[:, :2] += normal * (offset * fade)[:, None]
    return headings_along_path(out)


class RejoinTeacher:
    """PDM-Closed on the true world (privileged), its plan shaped by :func:`rejoin`."""

    name = "pdm-closed-rejoin"
    needs_sensors = False

    def __init__(self, rejoin_s: float = REJOIN_S) -> None:
        self.rejoin_s = rejoin_s

    def plan(self, query: PlanQuery) -> np.ndarray:
        if query.pdm_plan is None:
            raise ValueError("the teacher needs the privileged world state")
        return rejoin(query.pdm_plan(), self.rejoin_s)


class MixedPlanner:
    """DAgger's β-mixing: at each call the teacher's plan is executed with probability ``beta``,
    else the student's (Ross et al., 2011). The draw depends only on ``seed`` and the call's
    scene (its log and current token), so a rerun drives the same."""

    needs_sensors = True

    def __init__(self, student: Any, teacher: Any, beta: float, seed: int = 0) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must lie in [0, 1], got {beta}")
        self.student, self.teacher, self.beta, self.seed = student, teacher, beta, seed
        self.name = f"mixed({getattr(student, 'name', 'student')}, beta={beta:g})"
        self.needs_sensors = bool(getattr(student, "needs_sensors", True))

    def _teacher_turn(self, query: PlanQuery) -> bool:
        frame = query.scene.frames[query.scene.current_index]
        key = f"{self.seed}/{frame['log_name']}/{frame['token']}"
        draw = int(hashlib.sha256(key.encode()).hexdigest()[:12], 16) / float(16**12)
        return draw < self.beta

    def plan(self, query: PlanQuery) -> np.ndarray:
        if self.beta > 0.0 and self._teacher_turn(query):
            return self.teacher.plan(query)
        return self.student.plan(query)
