"""What one closed-loop rollout leaves behind, in one format that the metrics, the official
devkit's bridge and the pictures all read.

Everything is global (the map frame) and sampled on one 10 Hz clock ``times`` (seconds from the
scenario's start frame). The ego is the scorer's [T, 11] state array at the rear axle
(``artemis.world.scoring.states``: X, Y, HEADING, VX, VY, AX, AY, STEER, STEER_RATE,
YAW_RATE, YAW_ACCEL), as nuPlan's ``EgoState`` holds it. The expert is what the log's driver
did over the same clock (for nuPlan's progress along the expert route). Agents are one
:class:`AgentFrame` per step; traffic lights the lane connectors' states per step.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artemis.world.scoring.states import STATE_SIZE

FORMAT = 1
#: nuPlan's tracked-object categories the world writes (``gt_names`` of the NAVSIM logs).
AGENT_CATEGORIES = (
    "vehicle",
    "pedestrian",
    "bicycle",
    "traffic_cone",
    "barrier",
    "czone_sign",
    "generic_object",
)


@dataclass(frozen=True)
class ScenarioRef:
    """Where a rollout started: a frame of a generated log."""

    data_root: str
    split: str
    log_name: str
    start_frame: int
    map_location: str
    layout: str = ""
    manoeuvre: str = ""

    @property
    def scenario_id(self) -> str:
        return f"{self.log_name}@{self.start_frame:03d}"


@dataclass
class AgentFrame:
    """The agents at one step: ``boxes`` [N, 7] centre x, y, z, length, width, height, heading;
    ``velocities`` [N, 2] global; ``tokens`` stable per agent over the rollout."""

    tokens: list[str]
    categories: list[str]
    boxes: np.ndarray
    velocities: np.ndarray

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7)
        self.velocities = np.asarray(self.velocities, dtype=np.float64).reshape(-1, 2)
        n = len(self.tokens)
        if not (len(self.categories) == n == len(self.boxes) == len(self.velocities)):
            raise ValueError(
                f"agent frame: {n} tokens, {len(self.categories)} categories, "
                f"{len(self.boxes)} boxes, {len(self.velocities)} velocities"
            )


@dataclass
class PlanRecord:
    """One planner call: asked at ``t_request`` (sensors of that instant), in force from
    ``t_effective`` = t_request + latency; ``poses`` [8, 3] in the ego frame of ``t_request``."""

    t_request: float
    t_effective: float
    latency_s: float
    poses: np.ndarray


@dataclass
class RolloutHistory:
    scenario: ScenarioRef
    traffic: str  # "non_reactive" | "reactive"
    planner: str
    times: np.ndarray  # [T]
    ego: np.ndarray  # [T, 11]
    expert: np.ndarray  # [T, 11]
    agents: list[AgentFrame]
    lights: list[list[tuple[str, bool]]]  # per step: (lane connector id, is red)
    route_roadblock_ids: list[str]
    plans: list[PlanRecord] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64)
        self.ego = np.asarray(self.ego, dtype=np.float64)
        self.expert = np.asarray(self.expert, dtype=np.float64)
        steps = len(self.times)
        for name, states in (("ego", self.ego), ("expert", self.expert)):
            if states.shape != (steps, STATE_SIZE):
                raise ValueError(f"{name} must be [{steps}, {STATE_SIZE}], got {states.shape}")
        if len(self.agents) != steps or len(self.lights) != steps:
            raise ValueError(
                f"{steps} steps but {len(self.agents)} agent frames, {len(self.lights)} light frames"
            )

    @property
    def dt(self) -> float:
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 0.0

    def save(self, path: Path) -> Path:
        """One ``.npz``: the arrays, and the rest as a JSON string."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        counts = np.array([len(a.tokens) for a in self.agents], dtype=np.int64)
        header = {
            "format": FORMAT,
            "scenario": asdict(self.scenario),
            "traffic": self.traffic,
            "planner": self.planner,
            "agent_tokens": [t for a in self.agents for t in a.tokens],
            "agent_categories": [c for a in self.agents for c in a.categories],
            "lights": [[[c, bool(r)] for c, r in frame] for frame in self.lights],
            "route_roadblock_ids": list(self.route_roadblock_ids),
            "plan_times": [[p.t_request, p.t_effective, p.latency_s] for p in self.plans],
            "meta": self.meta,
        }
        empty = np.zeros((0, 7))
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            header=np.array(json.dumps(header)),
            times=self.times,
            ego=self.ego,
            expert=self.expert,
            agent_counts=counts,
            agent_boxes=np.concatenate([a.boxes for a in self.agents] or [empty]),
            agent_velocities=np.concatenate(
                [a.velocities for a in self.agents] or [np.zeros((0, 2))]
            ),
            plan_poses=np.array([p.poses for p in self.plans]).reshape(-1, 8, 3),
        )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path) -> RolloutHistory:
        with np.load(Path(path), allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("format") != FORMAT:
                raise ValueError(f"{path}: history format {header.get('format')}, want {FORMAT}")
            bounds = np.concatenate([[0], np.cumsum(data["agent_counts"])])
            boxes, velocities = data["agent_boxes"], data["agent_velocities"]
            agents = [
                AgentFrame(
                    header["agent_tokens"][lo:hi],
                    header["agent_categories"][lo:hi],
                    boxes[lo:hi],
                    velocities[lo:hi],
                )
                for lo, hi in itertools.pairwise(bounds)
            ]
            plans = [
                PlanRecord(float(a), float(b), float(c), poses)
                for (a, b, c), poses in zip(header["plan_times"], data["plan_poses"])
            ]
            return cls(
                scenario=ScenarioRef(**header["scenario"]),
                traffic=header["traffic"],
                planner=header["planner"],
                times=data["times"],
                ego=data["ego"],
                expert=data["expert"],
                agents=agents,
                lights=[[(str(c), bool(r)) for c, r in frame] for frame in header["lights"]],
                route_roadblock_ids=header["route_roadblock_ids"],
                plans=plans,
                meta=header["meta"],
            )
