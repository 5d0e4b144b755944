"""nuPlan's closed loop on a live synthetic world, with the planner's latency made explicit.

One rollout starts at a closed-loop scenario's frame (the world re-run from its seed up to
there, the ego where the log's driver had it) and runs ``horizon_s`` of simulated time at the
world's 10 Hz, or until the ego reaches the end of its route. Each tick:

1. the world as it is now: the logged agents (non-reactive), or the live traffic (reactive);
2. every ``1 / replan_hz`` s the planner is asked, from the NAVSIM scene the ego sees now: its
   cameras and LiDAR rendered at the ego's true pose, the ego status and the route's driving
   command, NAVSIM's 1.5 s of history at 2 Hz;
3. a plan asked for at t takes effect at t + L (:mod:`artemis.sim.latency`); until then the
   ego keeps tracking the plan before it. The scenario's first plan in force is the log's own
   future from the start (what the ego was doing when the planner took over);
4. the plan in force is tracked by the scorer's LQR tracker on the kinematic bicycle for one
   tick (:mod:`artemis.sim.tracking`), and the world steps (reactive traffic sees the ego).

The ``expert`` is the world's own driver moving the ego directly (no planner, no tracker): the
log itself, so its reactive and non-reactive rollouts are the same.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artemis.sim.history import AgentFrame, PlanRecord, RolloutHistory, ScenarioRef
from artemis.sim.lane_frame import LaneFrame, lane_record
from artemis.sim.latency import Latency
from artemis.sim.planners import ClosedLoopPlanner, PlanQuery
from artemis.sim.tracking import (
    PLAN_HEADINGS,
    PLAN_INTERVAL_S,
    ActivePlan,
    activate,
    headings_along_path,
    track_step,
)
from artemis.world.navsim.scene import Scene
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.states import HEADING, X, Y, to_local
from artemis.world.synthetic.live import LiveWorld, WorldSnapshot, lidar_rng

TRAFFIC = ("non_reactive", "reactive")
#: What the planner's ego status (velocity, acceleration) is: ``live`` as the log writer derives
#: it from the ego's state now; ``zero``; ``frozen`` at the scenario's start; ``no-acceleration``
#: the live velocity with the acceleration zeroed. The last three are probes of how much a
#: planner drives by its own status (a feedback loop) instead of its sensors.
EGO_STATUS = ("live", "zero", "frozen", "no-acceleration")
NAVSIM_HISTORY_FRAMES = 4  # the current frame and 3 before it, 0.5 s apart


@dataclass(frozen=True)
class LoopConfig:
    """The loop's settings: nuPlan's 15 s scenarios at 10 Hz by default."""

    horizon_s: float = 15.0
    replan_hz: float = 10.0
    traffic: str = "reactive"
    latency: Latency = field(default_factory=Latency)
    route_end_margin_m: float = 2.0
    cameras: tuple[str, ...] = ("CAM_L0", "CAM_F0", "CAM_R0")
    ego_status: str = "live"
    plan_headings: str = "planned"

    def __post_init__(self) -> None:
        if self.plan_headings not in PLAN_HEADINGS:
            raise ValueError(f"plan_headings {self.plan_headings!r}: one of {PLAN_HEADINGS}")
        if self.traffic not in TRAFFIC:
            raise ValueError(f"traffic {self.traffic!r}: one of {TRAFFIC}")
        if self.ego_status not in EGO_STATUS:
            raise ValueError(f"ego_status {self.ego_status!r}: one of {EGO_STATUS}")
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s must be > 0, got {self.horizon_s}")
        if self.replan_hz <= 0 or abs(10.0 / self.replan_hz - round(10.0 / self.replan_hz)) > 1e-9:
            raise ValueError(f"replan_hz {self.replan_hz}: 10 Hz divided by a whole number")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["latency"] = self.latency.label
        return out


@dataclass
class _Timing:
    """Wall seconds by part of the loop."""

    world: float = 0.0
    render: float = 0.0
    planner: float = 0.0
    tracker: float = 0.0

    def add(self, part: str, since: float) -> float:
        now = time.perf_counter()
        setattr(self, part, getattr(self, part) + now - since)
        return now


def _agent_frame(snapshot: WorldSnapshot) -> AgentFrame:
    return AgentFrame(
        [a.key for a in snapshot.agents],
        [a.name for a in snapshot.agents],
        np.array([a.box for a in snapshot.agents], dtype=np.float64).reshape(-1, 7),
        np.array([a.velocity for a in snapshot.agents], dtype=np.float64).reshape(-1, 2),
    )


def _lights(snapshot: WorldSnapshot) -> list[tuple[str, bool]]:
    return [(str(c), bool(r)) for c, r in snapshot.lights]


def _expert_run(world: LiveWorld, steps: int) -> tuple[np.ndarray, list[WorldSnapshot]]:
    """The world's own driver for ``steps`` ticks from now: the log at 10 Hz."""
    states, snapshots = [], []
    for _ in range(steps):
        states.append(world.ego_state())
        snapshots.append(world.snapshot())
        world.step()
    return np.array(states), snapshots


class _SceneBuilder:
    """The NAVSIM scene of one planner call: 4 frames at 2 Hz ending now, sensors rendered
    for the current one only (what the planners read)."""

    def __init__(
        self, world: LiveWorld, scenario: ScenarioRef, blob_root: Path, ego_status: str = "live"
    ) -> None:
        self.world, self.blob_root = world, blob_root
        self.ego_status = ego_status
        self._first_status: np.ndarray | None = None
        self.rng = lidar_rng(world.identity, scenario.start_frame)
        self.maps_root = Path(scenario.data_root) / "maps"
        self.scenario = scenario
        self._last: list[Path] = []

    def build(
        self,
        step: int,
        states: Callable[[int], np.ndarray],
        snapshot: WorldSnapshot,
        render: bool,
    ) -> Scene:
        for path in self._last:
            path.unlink(missing_ok=True)
        world = self.world
        stride = round(PLAN_INTERVAL_S / world.dt)
        frames = []
        for back in range(NAVSIM_HISTORY_FRAMES - 1, -1, -1):
            k = step - back * stride
            current = back == 0
            view = (
                snapshot if current else WorldSnapshot(snapshot.t - back * PLAN_INTERVAL_S, [], [])
            )
            keyframe = world.keyframe(states(k), view)
            token = f"cl{self.scenario.start_frame:03d}t{max(k, -999) + 1000:04d}"
            blobs = self.blob_root if (current and render) else None
            frames.append(world.frame(keyframe, token, blobs, self.rng))
        current = frames[-1]
        self._apply_status(current)
        if render:
            self._last = [
                self.blob_root / c["data_path"] for c in current["cams"].values() if c["data_path"]
            ]
            self._last.append(self.blob_root / current["lidar_path"])
        return Scene(frames, NAVSIM_HISTORY_FRAMES, self.blob_root, self.maps_root)

    def _apply_status(self, frame: dict[str, Any]) -> None:
        """The current frame's ego status as ``ego_status`` asks (see :data:`EGO_STATUS`)."""
        status = np.asarray(frame["ego_dynamic_state"], dtype=np.float64)
        if self._first_status is None:
            self._first_status = status.copy()
        if self.ego_status == "zero":
            frame["ego_dynamic_state"] = [0.0] * len(status)
        elif self.ego_status == "frozen":
            frame["ego_dynamic_state"] = [float(v) for v in self._first_status]
        elif self.ego_status == "no-acceleration":
            frame["ego_dynamic_state"] = [float(status[0]), float(status[1]), 0.0, 0.0]


def _pdm_plan(scene: Scene, state: np.ndarray, scoring: ScoringConfig) -> np.ndarray:
    from artemis.world.scoring.metric_cache import pdm_closed_plan

    poses, *_ = pdm_closed_plan(scene, state, scoring)
    stride = round(scoring.trajectory_interval / scoring.simulation.interval_length)
    index = np.arange(1, scoring.trajectory_poses + 1) * stride
    return to_local(state[[X, Y, HEADING]], poses[index])


def run_rollout(
    scenario: ScenarioRef,
    planner: ClosedLoopPlanner | None,
    config: LoopConfig,
    planner_name: str = "expert",
    scoring: ScoringConfig | None = None,
    start_state: np.ndarray | None = None,
) -> RolloutHistory:
    """Drive ``planner`` (``None``: the expert) through ``scenario``; see the module doc.

    ``start_state`` [11] puts the ego elsewhere than the log had it at the start (a perturbed
    start, :mod:`artemis.sim.recovery`); at zero latency the planner's first plan is then in
    force from the first tick, never the log's own future."""
    if start_state is not None and planner is None:
        raise ValueError("a perturbed start needs a planner: the expert drives the log's ego")
    scoring = scoring or ScoringConfig()
    sim, vehicle = scoring.simulation, scoring.vehicle
    timing = _Timing()
    started = time.perf_counter()
    needs_sensors = planner is not None and planner.needs_sensors
    world = LiveWorld(
        Path(scenario.data_root),
        scenario.split,
        scenario.log_name,
        cameras=config.cameras if needs_sensors else (),
        vehicle_wheel_base=vehicle.wheel_base,
    )
    if world.dt != sim.interval_length:
        raise ValueError(f"the world steps {world.dt} s, the tracker {sim.interval_length} s")
    before = world.run_to_frame(scenario.start_frame)
    steps = round(config.horizon_s / world.dt)
    plan_poses = scoring.trajectory_poses  # a plan's 8 poses, PLAN_INTERVAL_S apart (4 s)
    lookahead = round(plan_poses * PLAN_INTERVAL_S / world.dt)
    expert, logged = _expert_run(
        world.fork() if planner is not None else world, steps + lookahead + 1
    )
    history_states = np.array(before) if before else np.zeros((0, expert.shape[1]))
    ego: list[np.ndarray] = []
    agents: list[AgentFrame] = []
    lights: list[list[tuple[str, bool]]] = []
    plans: list[PlanRecord] = []
    call_wall_s: list[float] = []  # every planner call's wall time, whatever the latency model
    end = steps + 1
    if planner is None:
        for k in range(end):
            ego.append(expert[k])
            agents.append(_agent_frame(logged[k]))
            lights.append(_lights(logged[k]))
            if world_route_done(world, expert[k], config):
                break
    else:
        reactive = config.traffic == "reactive"
        state = expert[0].copy() if start_state is None else np.asarray(start_state, float).copy()
        if reactive:
            world.take_control(state)
        replan_every = round(1.0 / (config.replan_hz * world.dt))
        stride = round(PLAN_INTERVAL_S / world.dt)
        active: ActivePlan = activate(
            0.0,
            state,
            to_local(
                state[[X, Y, HEADING]],
                expert[stride : plan_poses * stride + 1 : stride][:, [X, Y, HEADING]],
            ),
            sim,
            vehicle,
        )
        pending: deque[tuple[float, ActivePlan]] = deque()

        def state_at(k: int) -> np.ndarray:
            if k >= 0:
                return ego[k] if k < len(ego) else state
            return history_states[k] if -k <= len(history_states) else history_states[0]

        with tempfile.TemporaryDirectory(prefix="artemis-sim-") as tmp:
            scenes = _SceneBuilder(world, scenario, Path(tmp), config.ego_status)
            for k in range(end):
                t = k * world.dt
                tick = time.perf_counter()
                snapshot = world.snapshot() if reactive else logged[k]
                tick = timing.add("world", tick)
                ego.append(state.copy())
                agents.append(_agent_frame(snapshot))
                lights.append(_lights(snapshot))
                if k == steps or world_route_done(world, state, config):
                    break
                if k % replan_every == 0:
                    scene = scenes.build(k, state_at, snapshot, needs_sensors)
                    tick = timing.add("render", tick)
                    future = expert[k + stride : k + plan_poses * stride + 1 : stride][
                        :, [X, Y, HEADING]
                    ]
                    now = state.copy()
                    query = PlanQuery(
                        scene, now, future, lambda s=scene, x=now: _pdm_plan(s, x, scoring)
                    )
                    poses = np.asarray(planner.plan(query), dtype=np.float64)
                    if config.plan_headings == "path" and poses.shape == (8, 3):
                        poses = headings_along_path(poses)
                    wall = time.perf_counter() - tick
                    tick = timing.add("planner", tick)
                    latency = config.latency.seconds(wall)
                    plan = activate(t, state, poses, sim, vehicle)
                    plans.append(PlanRecord(t, t + latency, latency, poses))
                    call_wall_s.append(wall)
                    pending.append((t + latency, plan))
                while pending and pending[0][0] <= t + 1e-9:
                    active = pending.popleft()[1]
                next_state = track_step(active, t, state, sim, vehicle)
                tick = timing.add("tracker", tick)
                if reactive:
                    world.step(next_state)
                    timing.add("world", tick)
                state = next_state
            shutil.rmtree(tmp, ignore_errors=True)
    count = len(ego)
    times = np.arange(count) * world.dt
    lanes = lane_record(LaneFrame(world.route_path), np.array(ego), times, plans)
    return RolloutHistory(
        scenario=scenario,
        traffic=config.traffic,
        planner=planner_name,
        times=times,
        ego=np.array(ego),
        expert=expert[:count],
        agents=agents,
        lights=lights,
        route_roadblock_ids=world.route_ids,
        plans=plans,
        meta={
            "loop": config.to_dict(),
            "wall_s": time.perf_counter() - started,
            "wall_s_by_part": asdict(timing),
            "simulated_s": (count - 1) * world.dt,
            "route_length_m": world.route_length,
            "route_done": world_route_done(world, ego[-1], config),
            "planner_call_wall_s": call_wall_s,
            "lane_frame": lanes,
        },
    )


def world_route_done(world: LiveWorld, state: np.ndarray, config: LoopConfig) -> bool:
    """The ego's rear axle is within the margin of its route's end."""
    return world.route_progress(state) >= world.route_length - config.route_end_margin_m
