"""A generated log's world, re-run from its seed and stepped live, so that a planner can drive
its ego in closed loop.

The world is rebuilt exactly as generation built it (the registry's seed and config, the same
network, traffic, pedestrians, signals and camera look), then stepped at ``sim_hz``. Until
:meth:`LiveWorld.take_control` the world's own driver moves the ego, as when the log was
written, so its states are the log's at 10 Hz. After it, the ego is wherever the caller puts
it (:meth:`LiveWorld.step`), and the traffic reacts to that pose: vehicles run the same IDM,
signal and yield logic against the ego's actual position and speed, and pedestrians wait for it.
:meth:`LiveWorld.fork` copies the world (sharing the immutable network), so one branch can run
the logged future (the non-reactive traffic and the expert) while another is driven.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from artemis.world.scoring.states import (
    AX,
    AY,
    HEADING,
    STATE_SIZE,
    STEER,
    VX,
    YAW_RATE,
    X,
    Y,
)
from artemis.world.synthetic import polylines as geo
from artemis.world.synthetic.commands import route_command
from artemis.world.synthetic.config import REGISTRY_JSON, WorldConfig
from artemis.world.synthetic.generate import WORLD_STREAM, split_key, tile_network, tile_spec
from artemis.world.synthetic.simulate import (
    Agent,
    Keyframe,
    SimResult,
    WorldSimulation,
    world_agents,
)
from artemis.world.synthetic.traffic import Follower
from artemis.world.synthetic.writer import LogContext, LogIdentity, SensorWriter, frame_record

#: The seed stream of what only the closed loop draws (the LiDAR's noise), after the network's
#: (0) and the world's (1), so the log's own draws are untouched.
CLOSED_LOOP_STREAM = 2
PROJECTION_WINDOW_M = 15.0  # how far along its route the ego's projection may move per step


class LiveWorldError(ValueError):
    """The log is not one of the data root's generated logs, or cannot be rebuilt."""


@dataclass(frozen=True)
class WorldSnapshot:
    """Every agent of the world at ``t`` (global boxes, the world's own :class:`Agent` rows)
    and every signalled connector's state."""

    t: float
    agents: list[Agent]
    lights: list[tuple[int, bool]]


def _registry_entry(data_root: Path, split: str) -> dict[str, Any]:
    path = Path(data_root) / "maps" / REGISTRY_JSON
    try:
        registry = json.loads(path.read_text())
    except FileNotFoundError:
        raise LiveWorldError(
            f"{path}: no registry of generated splits; closed loop needs a root written by "
            "`artemis world generate`"
        ) from None
    except json.JSONDecodeError as exc:
        raise LiveWorldError(f"{path}: not valid JSON ({exc})") from exc
    entry = registry.get("splits", {}).get(split)
    if entry is None:
        raise LiveWorldError(f"{path}: split {split!r} was not generated into this root")
    return entry


class ControlledEgo(Follower):
    """The ego once a planner drives it: its pose is the actual one, while ``s`` (its centre's
    arc length along the route, the projection of the actual rear axle) and ``v`` keep the
    junction, signal and yield logic of the traffic working on the route."""

    actual: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rear axle x, y, heading

    def rear_pose(self) -> tuple[float, float, float]:
        return self.actual

    def pose(self) -> tuple[float, float, float]:
        x, y, h = self.actual
        d = self.rear_offset
        return x + d * math.cos(h), y + d * math.sin(h), h


def _controlled(ego: Follower) -> ControlledEgo:
    """The same vehicle (every field and table), now placed from outside."""
    out = ControlledEgo.__new__(ControlledEgo)
    out.__dict__.update(vars(ego))
    out.actual = ego.rear_pose()
    return out


class LiveWorld:
    """One generated log's world in motion (see the module docstring)."""

    def __init__(
        self,
        data_root: Path,
        split: str,
        log_name: str,
        cameras: tuple[str, ...] = (),
        vehicle_wheel_base: float = 3.089,
    ) -> None:
        entry = _registry_entry(data_root, split)
        config = WorldConfig.from_dict(entry["config"])
        seed = int(entry["seed"])
        index = self._log_index(split, seed, int(entry["scenes"]), log_name, config)
        spec, net_rng = tile_spec(split, seed, index, config)
        net = tile_network(spec, net_rng, config)
        rng = np.random.default_rng(
            np.random.SeedSequence([seed, split_key(split), index, WORLD_STREAM])
        )
        self.config = replace(
            config, sensors=replace(config.sensors, rendered_cameras=tuple(cameras))
        )
        self.data_root, self.split, self.log_name = Path(data_root), split, log_name
        self.identity = LogIdentity(split, seed, index, spec.location)
        self.n_frames = spec.n_frames
        self.layout = spec.layout
        self.wheel_base = vehicle_wheel_base
        self._sim = WorldSimulation(net, config, spec.n_frames, rng)
        result = SimResult(net, self._sim.plan, [], self._sim.scenery)
        # The writer's draws follow the simulation's, as in generation: the log's camera look.
        self._sensors = SensorWriter(result, self.config, Path(), True, rng)
        self._step = 0
        self._warm = round(config.warmup_s * config.sim_hz)
        self.route_path = self._sim.plan.path
        self._route_s = geo.arc_length(self.route_path)
        self.route_ids = [str(g) for g in dict.fromkeys(self._sim.plan.route)]

    @staticmethod
    def _log_index(split: str, seed: int, scenes: int, log_name: str, config: WorldConfig) -> int:
        for index in range(scenes):
            spec, _ = tile_spec(split, seed, index, config)
            if LogIdentity(split, seed, index, spec.location).log_name == log_name:
                return index
        raise LiveWorldError(f"log {log_name!r} is not one of split {split!r}'s {scenes} logs")

    # ---- clock -----------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        return self._sim.dt

    @property
    def t(self) -> float:
        """Seconds since the log's first frame (negative during the warm-up)."""
        return (self._step - self._warm) * self.dt

    @property
    def controlled(self) -> bool:
        return isinstance(self._sim.ego, ControlledEgo)

    def run_to_frame(self, frame: int) -> list[np.ndarray]:
        """Step the world's own driver to log frame ``frame``; the ego state [11] of every tick
        stepped is returned, oldest first."""
        if self.controlled:
            raise LiveWorldError("the ego is already under outside control")
        target = self._warm + frame * self.config.steps_per_frame
        if target < self._step:
            raise LiveWorldError(f"frame {frame} is in the past (t = {self.t:.1f} s)")
        states = []
        while self._step < target:
            states.append(self.ego_state())
            self.step()
        return states

    # ---- the ego ---------------------------------------------------------------------------

    def ego_state(self) -> np.ndarray:
        """The ego's rear-axle state [11] (the scorer's layout): the world driver's, or what
        :meth:`step` last set."""
        ego = self._sim.ego
        if isinstance(ego, ControlledEgo):
            return self._actual_state.copy()
        x, y, h = ego.rear_pose()
        kappa = ego.kappa()
        state = np.zeros(STATE_SIZE)
        state[[X, Y, HEADING]] = x, y, h
        state[VX], state[AX] = ego.v, ego.a
        state[AY] = ego.v**2 * kappa
        state[YAW_RATE] = ego.v * kappa
        state[STEER] = math.atan(self.wheel_base * kappa)
        return state

    def take_control(self, state: np.ndarray) -> None:
        """From now on the ego is where :meth:`step` puts it (reactive traffic sees it)."""
        if self.controlled:
            return
        ego = _controlled(self._sim.ego)
        self._sim.vehicles = [ego if f is self._sim.ego else f for f in self._sim.vehicles]
        self._sim.ego = ego
        self._set_actual(np.asarray(state, dtype=np.float64))

    def _set_actual(self, state: np.ndarray) -> None:
        ego = self._sim.ego
        self._actual_state = state.copy()
        ego.actual = (float(state[X]), float(state[Y]), float(state[HEADING]))
        ego.s = self.route_progress(state, near=ego.s - ego.rear_offset) + ego.rear_offset
        ego.v, ego.a = max(float(state[VX]), 0.0), float(state[AX])

    def route_progress(self, state: np.ndarray, near: float | None = None) -> float:
        """Arc length of the rear axle's projection on the route (within a window of ``near``)."""
        xy = np.asarray(state[[X, Y]], dtype=np.float64)
        s, _ = geo.project_near(self.route_path, self._route_s, xy, near, PROJECTION_WINDOW_M)
        return s

    @property
    def route_length(self) -> float:
        return float(self._route_s[-1])

    def command(self, state: np.ndarray) -> int:
        """The driving command of the route at this pose, as the log writer derives it (the
        true command: the logs' deliberate disagreement noise is not drawn)."""
        pose = (float(state[X]), float(state[Y]), float(state[HEADING]))
        return route_command(self.route_path, pose, self.config.command)

    # ---- stepping --------------------------------------------------------------------------

    def step(self, next_state: np.ndarray | None = None) -> None:
        """Advance one tick from ``t``: every vehicle's IDM and every pedestrian react to the
        world as it is now (the ego's actual pose when controlled); then the controlled ego is
        put at ``next_state``."""
        if self.controlled and next_state is None:
            raise LiveWorldError("a controlled ego needs its next state")
        self._sim.step(self.t, record=False)
        self._step += 1
        if self.controlled:
            self._set_actual(np.asarray(next_state, dtype=np.float64))

    def fork(self) -> LiveWorld:
        """An independent copy of the world in its current state (the network is shared)."""
        memo = {id(self._sim.net): self._sim.net}
        memo[id(self._sensors)] = self._sensors
        return copy.deepcopy(self, memo)

    def snapshot(self) -> WorldSnapshot:
        """Every agent but the ego, now (the log's annotation rows, unfiltered)."""
        sim = self._sim
        alive = [f for f in sim.vehicles if f.alive]
        agents = world_agents(sim.ego, alive, sim.peds, sim.statics)
        return WorldSnapshot(self.t, agents, sim.signals.lights(self.t))

    # ---- what the ego sees -----------------------------------------------------------------

    def keyframe(self, state: np.ndarray, snapshot: WorldSnapshot) -> Keyframe:
        """The snapshot as the log writer's keyframe of an ego at ``state``: agents within the
        annotation range, the ego's dynamics from its state."""
        x, y, h = (float(v) for v in state[[X, Y, HEADING]])
        rear = self.config.ego.rear_axle_to_center
        cx, cy = x + rear * math.cos(h), y + rear * math.sin(h)
        reach = self.config.traffic.annotation_range_m
        near = [a for a in snapshot.agents if math.hypot(a.box[0] - cx, a.box[1] - cy) < reach]
        v = float(state[VX])
        return Keyframe(
            snapshot.t,
            (x, y, h),
            (cx, cy, h),
            0.0,
            v,
            float(state[AX]),
            v * float(state[YAW_RATE]),
            float(state[YAW_RATE]),
            near,
            snapshot.lights,
        )

    def frame(
        self,
        keyframe: Keyframe,
        token: str,
        blob_root: Path | None,
        lidar_rng: np.random.Generator | None = None,
        log_name: str | None = None,
    ) -> dict[str, Any]:
        """One OpenScene frame dict of ``keyframe``, as the log writer writes it; with a
        ``blob_root``, its cameras (those given at construction) and LiDAR are rendered there
        (paths relative to it), else the frame lists the paths only. ``log_name`` names the log
        the frame is written into (default: this world's log)."""
        log_name = log_name or self.log_name
        names = LogContext(
            ident=self.identity,
            log_name=log_name,
            log_token=f"closed-loop-{log_name}",
            scene_token=f"closed-loop-{log_name}",
            tokens=[token],
            route=self.route_ids,
            lidar_t=np.asarray(self.config.sensors.lidar_translation, float),
        )
        lidar_rel = f"{log_name}/MergedPointCloud/{token}.pcd"
        writer = self._sensors
        writer.sensors = blob_root is not None
        if writer.sensors:
            writer.blob_root = Path(blob_root)
            writer.make_dirs(log_name)
        cams = writer.cameras(keyframe, names, token)
        if writer.sensors:
            writer.lidar(keyframe, lidar_rel, lidar_rng or np.random.default_rng(0))
        command = self.command(self._keyframe_state(keyframe))
        return frame_record(names, 0, keyframe, command, cams, lidar_rel)

    @staticmethod
    def _keyframe_state(keyframe: Keyframe) -> np.ndarray:
        state = np.zeros(STATE_SIZE)
        state[[X, Y, HEADING]] = keyframe.ego_pose
        return state


def lidar_rng(identity: LogIdentity, start_frame: int) -> np.random.Generator:
    """The closed loop's own generator for one scenario's LiDAR noise."""
    return np.random.default_rng(
        np.random.SeedSequence(
            [
                identity.seed,
                split_key(identity.split),
                identity.index,
                CLOSED_LOOP_STREAM,
                start_frame,
            ]
        )
    )
