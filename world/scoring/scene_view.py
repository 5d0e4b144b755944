"""Ego states and object boxes of a NAVSIM :class:`Scene` in the scorer's global-frame layout."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from artemis.world.navsim.scene import Scene
from artemis.world.scoring.observation import AGENT_TYPES
from artemis.world.scoring.states import AX, AY, HEADING, STATE_SIZE, VX, VY, X, Y


def ego_state(scene: Scene, i: int) -> np.ndarray:
    """[11] state of window frame ``i``: pose, logged v/a (ego-local), zero steering/yaw rate.

    The velocity and acceleration are read as float32, as navsim's ``EgoStatus`` holds them (the
    devkit's ego states are built from those), whatever precision the log stores.
    """
    state = np.zeros(STATE_SIZE)
    state[[X, Y, HEADING]] = scene.ego_pose(i)
    velocity, acceleration, _ = scene.ego_status(i)
    state[[VX, VY]] = np.asarray(velocity, dtype=np.float32)
    state[[AX, AY]] = np.asarray(acceleration, dtype=np.float32)
    return state


def frame_time_s(scene: Scene, i: int) -> float:
    """Timestamp of window frame ``i`` in seconds."""
    return int(scene.frames[i]["timestamp"]) * 1e-6


@dataclass(frozen=True)
class Box:
    """One annotated object in the global frame; velocity is 0 for non-agents (as PDM)."""

    token: str
    kind: str
    x: float
    y: float
    heading: float
    length: float
    width: float
    vx: float
    vy: float


def frame_boxes(scene: Scene, i: int) -> list[Box]:
    """Annotated boxes of window frame ``i`` in the global frame."""
    agents = scene.agents_global(i)
    out = []
    for k, kind in enumerate(agents.names):
        b, v = agents.boxes[k], agents.velocities[k]
        moving = kind in AGENT_TYPES
        out.append(
            Box(
                agents.track_tokens[k],
                kind,
                float(b[0]),
                float(b[1]),
                float(b[6]),
                float(b[3]),
                float(b[4]),
                float(v[0]) if moving else 0.0,
                float(v[1]) if moving else 0.0,
            )
        )
    return out
