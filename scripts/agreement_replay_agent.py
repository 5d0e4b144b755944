"""A navsim agent that replays planned poses, for ``scripts/agreement_sweep.py``.

Runs inside the official NAVSIM devkit (``PYTHONPATH`` holds this folder); hydra::

    agent=constant_velocity_agent agent._target_=agreement_replay_agent.ReplayAgent \\
        +agent.json_path=FILE

``FILE`` is ``{token: [[x, y, heading] x 8]}`` in the current ego frame (rear axle, x forward,
y left), 0.5 s apart, the format of ``artemis eval --trajectories``. The poses reach the
devkit's scorer as float64, unchanged, so both scorers see the same numbers; NaN and infinite
values pass through as well (JSON's ``NaN`` / ``Infinity``), to see what the devkit does with
them. A token the file lacks raises, which the devkit reports as an invalid row.
"""

from __future__ import annotations

import json

import numpy as np
from navsim.agents.abstract_agent import AbstractAgent
from navsim.common.dataclasses import AgentInput, Scene, SensorConfig, Trajectory
from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling


class ReplayAgent(AbstractAgent):
    """Poses looked up by the scene's token (so it needs the scene)."""

    requires_scene = True

    def __init__(
        self,
        json_path: str,
        trajectory_sampling: TrajectorySampling | None = None,
    ) -> None:
        sampling = trajectory_sampling or TrajectorySampling(time_horizon=4, interval_length=0.5)
        super().__init__(sampling, requires_scene=True)
        self._json_path = json_path
        self._table: dict[str, list] = {}

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        with open(self._json_path) as handle:
            self._table = json.load(handle)

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene) -> Trajectory:
        token = scene.scene_metadata.initial_token
        if token not in self._table:
            raise KeyError(f"no trajectory for token {token} in {self._json_path}")
        poses = np.asarray(self._table[token], dtype=np.float64)
        return Trajectory(poses, self._trajectory_sampling)
