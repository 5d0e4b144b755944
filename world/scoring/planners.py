"""Torch-free planners the evaluator runs: constant velocity, constant turn rate, human,
PDM-Closed, a file.

A planner maps (scene, metric cache) to 8 poses ``[x, y, heading]`` in the current ego frame,
0.5 s apart. Planners here are picklable so scoring workers can run them.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from artemis.world.navsim.scene import Scene
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.metric_cache import MetricCache
from artemis.world.scoring.states import HEADING, X, Y, to_local
from artemis.world.scoring.trajectory import TrajectoryError, check_poses


class Planner(Protocol):
    name: str

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray: ...


class ConstantVelocityPlanner:
    """NAVSIM's ConstantVelocityAgent: current speed straight ahead, ``x = (i+1)·Δt·|v|``,
    with its arithmetic (:func:`navsim_constant_velocity_poses`), so both plan the same bits."""

    name = "constant-velocity"

    def __init__(self, config: ScoringConfig):
        self.config = config

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray:
        velocity, _, _ = scene.ego_status()
        return navsim_constant_velocity_poses(velocity, self.config)


def navsim_constant_velocity_poses(velocity: np.ndarray, config: ScoringConfig) -> np.ndarray:
    """The poses navsim's agent plans from an ego velocity: the float32 ``EgoStatus`` velocity's
    squares summed in float32, the square root and the products in float64 (its numpy 1.x
    promotes ``float32 ** 0.5``), the poses stored as float32."""
    v = np.asarray(velocity[:2], dtype=np.float32)
    speed = float(np.float64((v**2).sum(-1)) ** 0.5)
    dt = config.trajectory_interval
    poses = [[(i + 1) * dt * speed, 0.0, 0.0] for i in range(config.trajectory_poses)]
    return np.array(poses, dtype=np.float32).astype(np.float64)


def constant_velocity_poses(speed: float, config: ScoringConfig) -> np.ndarray:
    steps = np.arange(1, config.trajectory_poses + 1) * config.trajectory_interval
    return np.column_stack([steps * speed, np.zeros_like(steps), np.zeros_like(steps)])


class ConstantTurnRatePlanner:
    """CTRV: the current speed and yaw rate held for the horizon, the yaw rate from the ego
    status alone as ``ω = a_y / |v|`` (lateral acceleration over speed; straight below
    ``MIN_SPEED``). The kinematic reference for what a planner adds beyond its ego-status
    input in curves: it knows the current curvature but not the road ahead."""

    name = "constant-turn-rate"
    MIN_SPEED = 1.0

    def __init__(self, config: ScoringConfig):
        self.config = config

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray:
        velocity, acceleration, _ = scene.ego_status()
        speed = float(np.hypot(*velocity[:2]))
        yaw_rate = float(acceleration[1]) / speed if speed >= self.MIN_SPEED else 0.0
        return constant_turn_rate_poses(speed, yaw_rate, self.config)


def constant_turn_rate_poses(speed: float, yaw_rate: float, config: ScoringConfig) -> np.ndarray:
    """Poses on the arc of radius ``speed / yaw_rate`` (straight ahead when ``yaw_rate`` is 0)."""
    t = np.arange(1, config.trajectory_poses + 1) * config.trajectory_interval
    heading = yaw_rate * t
    if abs(yaw_rate) < 1e-9:
        return constant_velocity_poses(speed, config)
    radius = speed / yaw_rate
    return np.column_stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading])


class HumanPlanner:
    """The logged (ground-truth) future of the ego."""

    name = "human"

    def __init__(self, config: ScoringConfig):
        self.config = config

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray:
        return scene.ego_future_trajectory(self.config.trajectory_poses)


class PDMClosedPlanner:
    """PDM-Closed's trajectory from the metric cache, subsampled to the 8 poses at 0.5 s."""

    name = "pdm-closed"

    def __init__(self, config: ScoringConfig):
        self.config = config

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray:
        return pdm_closed_poses(cache, self.config)


def pdm_closed_poses(cache: MetricCache, config: ScoringConfig) -> np.ndarray:
    stride = round(config.trajectory_interval / config.simulation.interval_length)
    idx = np.arange(1, config.trajectory_poses + 1) * stride
    return to_local(cache.initial_state[[X, Y, HEADING]], cache.pdm_poses[idx])


class TrajectoriesPlanner:
    """Poses read from ``{token: [[x, y, heading] × 8]}`` (a JSON file or a mapping)."""

    name = "trajectories"

    def __init__(
        self,
        trajectories: Mapping[str, Any],
        config: ScoringConfig,
        source: str = "file",
        name: str = "trajectories",
    ):
        self.source, self.name = source, name
        self.trajectories: dict[str, np.ndarray] = {}
        errors = []
        for token, poses in trajectories.items():
            try:
                self.trajectories[str(token)] = check_poses(poses, config, f"token {token!r}")
            except TrajectoryError as exc:
                errors.append(str(exc))
        if errors:
            shown = "; ".join(errors[:20]) + (
                f"; … {len(errors) - 20} more" if len(errors) > 20 else ""
            )
            raise TrajectoryError(f"{source}: {len(errors)} malformed trajectories: {shown}")

    @classmethod
    def from_file(cls, path: Path, config: ScoringConfig) -> TrajectoriesPlanner:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise TrajectoryError(f"{path}: trajectories file not found") from None
        except json.JSONDecodeError as exc:
            raise TrajectoryError(f"{path}: not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise TrajectoryError(
                f"{path}: expected an object {{token: [[x, y, heading] × 8]}}, "
                f"got {type(data).__name__}"
            )
        return cls(data, config, source=str(path))

    def check_tokens(self, tokens: Iterable[str]) -> list[str]:
        """Raise naming the split tokens the file lacks; warn on (and return) the extra ones."""
        tokens = list(tokens)
        missing = [t for t in tokens if t not in self.trajectories]
        if missing:
            raise TrajectoryError(
                f"{self.source}: no trajectory for {len(missing)} token(s) of the split: "
                f"{missing[:20]}"
            )
        wanted = set(tokens)
        extra = sorted(t for t in self.trajectories if t not in wanted)
        if extra:
            warnings.warn(
                f"{self.source}: {len(extra)} token(s) are not in the evaluated split and were "
                f"not scored: {extra[:20]}",
                stacklevel=2,
            )
        return extra

    def plan(self, scene: Scene, cache: MetricCache) -> np.ndarray:
        if scene.token not in self.trajectories:
            raise TrajectoryError(f"{self.source}: no trajectory for token {scene.token!r}")
        return self.trajectories[scene.token]


BUILTIN = {
    "constant-velocity": ConstantVelocityPlanner,
    "constant-turn-rate": ConstantTurnRatePlanner,
    "human": HumanPlanner,
    "pdm-closed": PDMClosedPlanner,
}


def builtin_planner(name: str, config: ScoringConfig) -> Planner:
    if name not in BUILTIN:
        raise ValueError(f"unknown planner {name!r}; torch-free planners are {sorted(BUILTIN)}")
    return BUILTIN[name](config)


def write_trajectories(path: Path, trajectories: Mapping[str, np.ndarray]) -> None:
    """Write ``{token: poses}`` in the ``--trajectories`` format."""
    data = {t: np.asarray(p, dtype=np.float64).tolist() for t, p in trajectories.items()}
    if any(not math.isfinite(v) for poses in data.values() for pose in poses for v in pose):
        raise TrajectoryError(f"{path}: refusing to write non-finite poses")
    Path(path).write_text(json.dumps(data))
