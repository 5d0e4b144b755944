"""Recovery data: perturbed starts on training logs, labelled by a teacher that drives back.

An expert log never shows the ego off its lane centre, so a planner trained on it alone never
learns to steer back (ChauffeurNet's finding; PlanTF's and Diffusion Planner's augmentations).
This module writes what a good driver does from where the ego is not supposed to be:

1. at a closed-loop start of a training log (:func:`artemis.world.scenarios.list_closed_loop`,
   never a held-out split), the ego is moved: sideways, turned and sped up or slowed down
   (:class:`PerturbationConfig`, drawn per sample from the run's seed);
2. the teacher, PDM-Closed on the map and the true agents, drives from there for
   ``future_frames`` x 0.5 s in the live world with reactive traffic (the scorer's LQR tracker
   on the kinematic bicycle, :func:`artemis.sim.loop.run_rollout`): its rollout is the label;
3. the label is kept only if that rollout never leaves the drivable area (a start that is
   partly off it, at the kerb where a drifting planner ends up, must be fully back within
   ``recover_within_s``), collides with nothing at fault and does not reach the route's end
   first (a label that leaves the road teaches leaving the road); every drop is counted with
   its reason;
4. a kept sample is written as an ordinary NAVSIM log of 4 + ``future_frames`` frames: the
   history is the log's own, moved rigidly with the perturbation (an ego that was offset all
   along), the current frame's cameras and LiDAR are rendered at the perturbed pose by the
   world's own renderer, the future frames are the teacher's rollout with the agents that
   reacted to it. ``artemis cache`` and ``artemis train --split train,recovery`` read it as
   any split, as does the official devkit's loader.

Each sample's perturbation, source and fate is a JSON file under ``<data>/recovery/<split>/``
(the resumable record: a rerun skips what is there; training may weight or filter by it).
"""

from __future__ import annotations

import json
import math
import pickle
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from artemis.sim.history import ScenarioRef
from artemis.sim.loop import LoopConfig, run_rollout
from artemis.sim.teacher import REJOIN_S, RejoinTeacher
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.states import HEADING, VX, X, Y, to_global
from artemis.world.synthetic.live import LiveWorld, WorldSnapshot, lidar_rng
from artemis.world.synthetic.simulate import Agent
from artemis.world.synthetic.writer import token

RECOVERY_DIR = "recovery"
HISTORY_FRAMES = 3  # frames before the current one: NAVSIM's 4-frame history
FRAME_TICKS = 5  # world ticks (10 Hz) per log frame (2 Hz)
REJOIN_TEACHER = RejoinTeacher.name
TEACHERS = (REJOIN_TEACHER, "pdm-closed")


@dataclass(frozen=True)
class PerturbationConfig:
    """How far a start is moved. Each component is applied with its probability, its magnitude
    uniform in its range and its sign random: lateral 0.25-2 m, heading 5-30 deg, speed within
    ±30 % (the ranges of the issue that asked for this; PlanTF perturbs the same three)."""

    lateral_m: tuple[float, float] = (0.25, 2.0)
    heading_deg: tuple[float, float] = (5.0, 30.0)
    speed_fraction: float = 0.3
    p_lateral: float = 1.0
    p_heading: float = 0.5
    p_speed: float = 0.5

    def draw(self, rng: np.random.Generator) -> Perturbation:
        def signed(lo: float, hi: float, p: float) -> float:
            if rng.random() >= p:
                return 0.0
            return float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi))

        lateral = signed(*self.lateral_m, self.p_lateral)
        heading = signed(*self.heading_deg, self.p_heading)
        speed = signed(0.0, self.speed_fraction, self.p_speed)
        return Perturbation(lateral, heading, 1.0 + speed)


@dataclass(frozen=True)
class Perturbation:
    """Left + lateral shift [m], heading change [deg, left +], speed factor."""

    lateral_m: float
    heading_deg: float
    speed_factor: float

    def apply(self, state: np.ndarray) -> np.ndarray:
        """The ego state [11] moved: shifted along its left normal, turned about the new rear
        axle, its speed scaled (its acceleration, steering and yaw rate kept)."""
        out = np.asarray(state, dtype=np.float64).copy()
        h = float(state[HEADING])
        out[X] -= self.lateral_m * math.sin(h)
        out[Y] += self.lateral_m * math.cos(h)
        out[HEADING] = h + math.radians(self.heading_deg)
        out[VX] = max(float(state[VX]) * self.speed_factor, 0.0)
        return out

    def move_pose(self, pose: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        """``pose`` [x, y, h] moved rigidly as ``anchor`` [11] is moved by :meth:`apply`."""
        return rigid_move(pose, anchor, self.apply(anchor))


def rigid_move(pose: np.ndarray, anchor: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """``pose`` [x, y, h] under the rigid motion that takes state ``anchor`` to ``moved``."""
    dh = float(moved[HEADING] - anchor[HEADING])
    c, s = math.cos(dh), math.sin(dh)
    dx, dy = pose[0] - anchor[X], pose[1] - anchor[Y]
    return np.array([moved[X] + c * dx - s * dy, moved[Y] + s * dx + c * dy, float(pose[2]) + dh])


@dataclass(frozen=True)
class RecoveryConfig:
    """One recovery split: where from, how many samples per start, how far ahead the label."""

    data_root: str
    source_split: str
    out_split: str
    seed: int = 0
    samples_per_start: int = 1
    stride: int = 4
    future_frames: int = 10
    cameras: tuple[str, ...] = ("CAM_L0", "CAM_F0", "CAM_R0")
    perturbation: PerturbationConfig = field(default_factory=PerturbationConfig)
    recover_within_s: float = 1.5
    #: PDM-Closed's lateral offsets for the teacher. The devkit's (-1, +1) m let it pick the
    #: path beside the centreline nearest a displaced ego and stay there (measured: from +1.5 m
    #: it was still at +1.3 m 5 s later), which teaches staying displaced; the teacher plans
    #: on the centreline only, so its label steers back to the lane centre.
    teacher_lateral_offsets: tuple[float, ...] = ()
    #: What the future frames hold. ``plan``: the teacher's first plan from the perturbed start
    #: (8 poses to 4 s; the last frames continue its last step at constant velocity), what a
    #: planner must ask of the tracker so that the tracked ego comes back. ``rollout``: where
    #: the tracked teacher actually went, which lags its plan (the LQR closes a lateral error
    #: slowly), so a student that copies it asks for less than it needs.
    label: str = "plan"
    #: ``pdm-closed-rejoin``: PDM-Closed's plan shaped into a smooth rejoin of its centreline
    #: over ``rejoin_s`` (:mod:`artemis.sim.teacher`); ``pdm-closed``: its plan as it is.
    teacher: str = REJOIN_TEACHER
    rejoin_s: float = REJOIN_S

    def __post_init__(self) -> None:
        if self.label not in ("plan", "rollout"):
            raise ValueError(f"label {self.label!r}: plan or rollout")
        if self.teacher not in TEACHERS:
            raise ValueError(f"teacher {self.teacher!r}: one of {TEACHERS}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class RecoveryTask:
    """One sample: a start of a source log and the index of its draw; or, with ``state``, an
    ego state [11] given from outside (one a student visited, :mod:`artemis.dagger`), which
    replaces the drawn perturbation."""

    scenario: ScenarioRef
    sample: int
    state: tuple[float, ...] | None = None
    tag: str = "r"

    @property
    def log_name(self) -> str:
        """The written log's name: the source log's with the start and the draw appended."""
        return f"{self.scenario.log_name}_{self.tag}{self.scenario.start_frame:03d}s{self.sample}"


def record_dir(config: RecoveryConfig) -> Path:
    return Path(config.data_root) / RECOVERY_DIR / config.out_split


def _rng(config: RecoveryConfig, task: RecoveryTask) -> np.random.Generator:
    key = int(token("recovery", config.seed, task.scenario.scenario_id, task.sample), 16)
    return np.random.default_rng(key)


def _agents(frame: Any) -> list[Agent]:
    """A rollout's :class:`AgentFrame` as the world's agent rows (the colour only paints)."""
    return [
        Agent(key, name, tuple(box), tuple(vel), (128, 128, 128))
        for key, name, box, vel in zip(
            frame.tokens, frame.categories, frame.boxes, frame.velocities
        )
    ]


def _history(world: LiveWorld, start: int) -> list[tuple[np.ndarray, WorldSnapshot]]:
    """The log's ego state and world snapshot at each history frame and at ``start``."""
    out = []
    for frame in range(start - HISTORY_FRAMES, start + 1):
        world.run_to_frame(frame)
        out.append((world.ego_state(), world.snapshot()))
    return out


def teacher_check(
    history: Any, score: Any, needed_ticks: int, recover_within_s: float
) -> str | None:
    """Why a teacher rollout cannot be a label (None: it can)."""
    report = score.report
    if len(history.times) < needed_ticks:
        return "route_end"
    if report.off_drivable_departures > 0:
        return "left_drivable"
    if report.last_off_drivable_s is not None and report.last_off_drivable_s > recover_within_s:
        return "not_back_on_drivable"
    if report.at_fault_collisions > 0:
        return "collision"
    return None


def teacher_scoring(lateral_offsets: tuple[float, ...]) -> ScoringConfig:
    """The scorer's config with these PDM-Closed lateral offsets (the teacher's)."""
    base = ScoringConfig()
    return replace(base, pdm_closed=replace(base.pdm_closed, lateral_offsets=lateral_offsets))


def frame_token(out_split: str, log_name: str, index: int) -> str:
    """The token of frame ``index`` of a written sample log (``HISTORY_FRAMES``: its scene)."""
    return token("recovery", out_split, log_name, index)


def make_sample(task: RecoveryTask, config: RecoveryConfig) -> dict[str, Any]:
    """Perturb, roll the teacher out, check it and write the log; the sample's record."""
    from artemis.sim.metrics import score_rollout
    from artemis.sim.planners import PlannerSpec, build_planner

    scenario = task.scenario
    rng = _rng(config, task)
    perturbation = config.perturbation.draw(rng) if task.state is None else None
    record: dict[str, Any] = {
        "log_name": task.log_name,
        "source_split": config.source_split,
        "source_log": scenario.log_name,
        "start_frame": scenario.start_frame,
        "layout": scenario.layout,
        "manoeuvre": scenario.manoeuvre,
        "perturbation": asdict(perturbation) if perturbation is not None else None,
        "visited_state": list(task.state) if task.state is not None else None,
        "teacher": config.teacher,
    }
    if scenario.start_frame < HISTORY_FRAMES:
        return record | {"kept": False, "reason": "no_history"}
    world = LiveWorld(
        Path(config.data_root), config.source_split, scenario.log_name, cameras=config.cameras
    )
    past = _history(world, scenario.start_frame)
    log_state = past[-1][0]
    start_state = (
        perturbation.apply(log_state)
        if perturbation is not None
        else np.asarray(task.state, dtype=np.float64)
    )
    teacher = (
        RejoinTeacher(config.rejoin_s)
        if config.teacher == REJOIN_TEACHER
        else build_planner(PlannerSpec("pdm-closed"), Path(config.data_root), config.source_split)
    )
    loop = LoopConfig(
        horizon_s=config.future_frames * FRAME_TICKS * world.dt,
        replan_hz=2.0,
        traffic="reactive",
        cameras=(),
    )
    rollout = run_rollout(
        scenario,
        teacher,
        loop,
        config.teacher,
        teacher_scoring(tuple(config.teacher_lateral_offsets)),
        start_state=start_state,
    )
    score = score_rollout(rollout)
    ticks = config.future_frames * FRAME_TICKS + 1
    reason = teacher_check(rollout, score, ticks, config.recover_within_s)
    lane = rollout.meta["lane_frame"]
    record |= {
        "start_offset_m": lane["tick_offset_m"][0],
        "start_heading_error_deg": math.degrees(lane["tick_heading_error_rad"][0]),
        "rollout_end_offset_m": lane["tick_offset_m"][-1],
        "plan_end_offset_m": lane["plan_offset_m"][0],
        "start_off_drivable": score.report.first_off_drivable_s == 0.0,
    }
    if reason is not None:
        return record | {"kept": False, "reason": reason}
    _write_log(task, config, world, past, log_state, start_state, rollout)
    return record | {"kept": True, "reason": None}


def _write_log(
    task: RecoveryTask,
    config: RecoveryConfig,
    world: LiveWorld,
    past: list[tuple[np.ndarray, WorldSnapshot]],
    log_state: np.ndarray,
    start_state: np.ndarray,
    rollout: Any,
) -> None:
    name = task.log_name
    root = Path(config.data_root)
    blobs = root / "sensor_blobs" / config.out_split
    keyframes = []
    for state, snapshot in past[:-1]:
        moved = state.copy()
        moved[[X, Y, HEADING]] = rigid_move(state[[X, Y, HEADING]], log_state, start_state)
        keyframes.append(world.keyframe(moved, snapshot))
    keyframes.append(world.keyframe(start_state, past[-1][1]))
    t0 = past[-1][1].t
    labels = label_states(rollout, start_state, config)
    for j in range(1, config.future_frames + 1):
        k = j * FRAME_TICKS
        lights = [(int(c), bool(r)) for c, r in rollout.lights[k]]
        snapshot = WorldSnapshot(t0 + float(rollout.times[k]), _agents(rollout.agents[k]), lights)
        keyframes.append(world.keyframe(labels[j - 1], snapshot))
    tokens = [frame_token(config.out_split, name, i) for i in range(len(keyframes))]
    current = HISTORY_FRAMES
    frames = []
    for i, keyframe in enumerate(keyframes):
        render = i == current
        frame = world.frame(
            keyframe,
            tokens[i],
            blobs if render else None,
            lidar_rng(world.identity, task.scenario.start_frame) if render else None,
            log_name=name,
        )
        frame["frame_idx"] = i
        frame["sample_prev"] = tokens[i - 1] if i > 0 else None
        frame["sample_next"] = tokens[i + 1] if i + 1 < len(tokens) else None
        frame["log_token"] = frame["scene_token"] = token("recovery-log", config.out_split, name)
        frames.append(frame)
    logs = root / "navsim_logs" / config.out_split
    logs.mkdir(parents=True, exist_ok=True)
    tmp = logs / f".{name}.pkl.tmp"
    with open(tmp, "wb") as fh:
        pickle.dump(frames, fh, protocol=4)
    tmp.replace(logs / f"{name}.pkl")


def label_states(rollout: Any, start_state: np.ndarray, config: RecoveryConfig) -> np.ndarray:
    """[future_frames, 11] ego states of the future frames (see ``RecoveryConfig.label``)."""
    ticks = np.arange(1, config.future_frames + 1) * FRAME_TICKS
    if config.label == "rollout":
        return rollout.ego[ticks].copy()
    plan = np.asarray(rollout.plans[0].poses, dtype=np.float64)  # [8, 3], ego frame at t = 0
    extra = config.future_frames - len(plan)
    if extra > 0:
        step = plan[-1] - plan[-2]
        plan = np.vstack([plan, plan[-1] + step * np.arange(1, extra + 1)[:, None]])
    poses = to_global(start_state[[X, Y, HEADING]], plan[: config.future_frames])
    states = np.zeros((config.future_frames, len(start_state)))
    states[:, [X, Y, HEADING]] = poses
    interval = FRAME_TICKS * 0.1
    previous = np.vstack([start_state[None, [X, Y]], poses[:-1, :2]])
    states[:, VX] = np.linalg.norm(poses[:, :2] - previous, axis=1) / interval
    return states


def write_record(config: RecoveryConfig, record: dict[str, Any]) -> None:
    folder = record_dir(config)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{record['log_name']}.json"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(path)


def read_records(config: RecoveryConfig) -> list[dict[str, Any]]:
    return records_in(record_dir(config))


def records_in(folder: Path) -> list[dict[str, Any]]:
    """Every sample record of a recovery split's record folder, kept or dropped."""
    return [
        json.loads(p.read_text())
        for p in sorted(folder.glob("*.json"))
        if p.stem != "config" and p.stem != "summary"
    ]


def recovery_tasks(config: RecoveryConfig) -> list[RecoveryTask]:
    """Every (start, draw) of the source split: its closed-loop starts ``stride`` frames apart
    with ``future_frames`` of log ahead."""
    from artemis.world.scenarios import list_closed_loop

    root = Path(config.data_root)
    starts = list_closed_loop(root, config.source_split, config.stride, config.future_frames)
    return [
        RecoveryTask(
            ScenarioRef(
                str(root.resolve()),
                config.source_split,
                s.log_name,
                s.start_frame,
                s.map_location,
                s.layout,
                s.manoeuvre,
            ),
            sample,
        )
        for s in starts
        for sample in range(config.samples_per_start)
    ]


_CONFIG: dict[str, RecoveryConfig] = {}


def _init_worker(config: RecoveryConfig) -> None:
    _CONFIG["config"] = config


def _run_in_worker(task: RecoveryTask) -> dict[str, Any]:
    config = _CONFIG["config"]
    try:
        record = make_sample(task, config)
    except Exception as exc:  # one sample's failure is a record, never the run's crash
        record = {
            "log_name": task.log_name,
            "source_log": task.scenario.log_name,
            "start_frame": task.scenario.start_frame,
            "kept": False,
            "reason": f"error: {type(exc).__name__}: {exc}",
        }
        return record  # not recorded: a rerun tries it again
    write_record(config, record)
    return record


def summarise_records(records: list[dict[str, Any]]) -> dict[str, Any]:
    """How many samples were kept and why the others were dropped."""
    dropped: dict[str, int] = {}
    for r in records:
        if not r["kept"]:
            key = r["reason"] if not str(r["reason"]).startswith("error") else "error"
            dropped[key] = dropped.get(key, 0) + 1
    kept = [r for r in records if r["kept"]]
    return {
        "samples": len(records),
        "kept": len(kept),
        "dropped": dropped,
        "kept_abs_start_offset_m_mean": float(np.mean([abs(r["start_offset_m"]) for r in kept]))
        if kept
        else None,
        "kept_abs_rollout_end_offset_m_mean": float(
            np.mean([abs(r["rollout_end_offset_m"]) for r in kept])
        )
        if kept
        else None,
    }


def generate_recovery(
    config: RecoveryConfig,
    workers: int = 1,
    engine: str = "auto",
    limit: int | None = None,
    tasks: list[RecoveryTask] | None = None,
) -> dict[str, Any]:
    """Write the recovery split (resumable: samples with a record are skipped); its summary,
    also written to ``<data>/recovery/<split>/summary.json`` with the config. ``tasks``
    replaces the split's own starts (DAgger's visited states); ``limit`` keeps that many,
    spread evenly over them."""
    from artemis.core.parallel import run_tasks

    if config.out_split == config.source_split:
        raise ValueError("the recovery split must not overwrite its source split")
    folder = record_dir(config)
    config_path = folder / "config.json"
    if config_path.exists():
        previous = json.loads(config_path.read_text())
        if previous != json.loads(json.dumps(config.to_dict())):
            raise ValueError(f"{folder} holds a recovery split of another config; use a new split")
    folder.mkdir(parents=True, exist_ok=True)
    config_path.write_text(json.dumps(config.to_dict(), indent=1) + "\n")
    tasks = recovery_tasks(config) if tasks is None else list(tasks)
    if limit is not None and len(tasks) > limit:
        tasks = [tasks[i] for i in np.linspace(0, len(tasks) - 1, limit).round().astype(int)]
    done = {r["log_name"] for r in read_records(config)}
    todo = [t for t in tasks if t.log_name not in done]
    errors = [
        r
        for r in run_tasks(
            _run_in_worker, todo, workers, engine, None, _init_worker, (config,), ordered=False
        )
        if str(r["reason"]).startswith("error")
    ]
    wanted = {t.log_name for t in tasks}
    records = [r for r in read_records(config) if r["log_name"] in wanted]
    summary = summarise_records(records + errors) | {"config": config.to_dict()}
    summary["errors"] = [{"log_name": r["log_name"], "reason": r["reason"]} for r in errors[:20]]
    (folder / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary
