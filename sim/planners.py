"""The planners ``artemis sim`` drives with, named by one spec string:

- ``expert``: the world's own driver (IDM on the route, signals, yielding) controls the ego
  directly, no tracker: the upper reference;
- ``log-replay``: the logged future of the ego, tracked from the ego's actual state (nuPlan's
  log-future planner);
- ``constant-velocity``, ``constant-turn-rate``: the scorer's kinematic baselines;
- ``pdm-closed``: PDM-Closed on the map, the route and the true agents (privileged);
- ``ego-mlp[:SPLIT]``: the ego-status MLP, trained on SPLIT's tokens (default: the simulated
  split);
- ``bundle:DIR``: an exported bundle in process, through the service's own runtime;
- ``checkpoint:FILE``: a PyTorch checkpoint;
- ``url:http://HOST:PORT``: a running service, through ``POST /plan`` with the SDK.

A planner maps a :class:`PlanQuery` (the NAVSIM scene the ego sees now, with its sensors
rendered at the ego's true pose, plus privileged state for the references) to 8 poses in the
ego frame, 0.5 s apart. :func:`parse_planner_spec` checks a spec before anything runs.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from artemis.world.navsim.scene import Scene
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.states import HEADING, X, Y, to_local

KINEMATIC = ("constant-velocity", "constant-turn-rate")
SIMPLE = ("expert", "log-replay", *KINEMATIC, "pdm-closed")
PREFIXED = ("ego-mlp", "bundle", "checkpoint", "url")
PATH_KINDS = ("bundle", "checkpoint")


class PlannerSpecError(ValueError):
    """A planner spec names no planner, or a bundle, checkpoint or URL that cannot be used."""


@dataclass
class PlanQuery:
    """What a planner may see at one call: ``scene`` (its current frame is now),
    ``state`` [11] the ego's true global state, ``expert_future`` [8, 3] the logged ego's
    global poses 0.5..4 s ahead (log replay only) and ``pdm_plan`` a callable giving
    PDM-Closed's plan on the true world (privileged)."""

    scene: Scene
    state: np.ndarray
    expert_future: np.ndarray | None = None
    pdm_plan: Callable[[], np.ndarray] | None = None


class ClosedLoopPlanner(Protocol):
    name: str
    needs_sensors: bool

    def plan(self, query: PlanQuery) -> np.ndarray: ...


@dataclass(frozen=True)
class PlannerSpec:
    kind: str
    argument: str = ""

    @property
    def text(self) -> str:
        return f"{self.kind}:{self.argument}" if self.argument else self.kind

    def same_as(self, text: str) -> bool:
        """Whether ``text`` (a spec as a run folder recorded it) names this planner: a bundle
        or checkpoint by the file it resolves to, so a relative and an absolute path agree."""
        try:
            other = parse_planner_spec(text) if text != self.text else self
        except PlannerSpecError:
            return False
        if other.kind != self.kind:
            return False
        if self.kind in PATH_KINDS:
            return Path(other.argument).resolve() == Path(self.argument).resolve()
        return other.argument == self.argument


def parse_planner_spec(text: str) -> PlannerSpec:
    """Refuse an unknown planner, a missing bundle or checkpoint, or a malformed URL."""
    kind, _, argument = str(text).partition(":")
    if kind in SIMPLE:
        if argument:
            raise PlannerSpecError(f"planner {kind!r} takes no argument, got {text!r}")
        return PlannerSpec(kind)
    if kind not in PREFIXED:
        raise PlannerSpecError(
            f"unknown planner {text!r}; planners are {', '.join(SIMPLE)}, ego-mlp[:SPLIT], "
            "bundle:DIR, checkpoint:FILE, url:http://HOST:PORT"
        )
    if kind == "ego-mlp":
        return PlannerSpec(kind, argument)
    if not argument:
        raise PlannerSpecError(f"planner {kind!r} needs an argument: {kind}:...")
    if kind in PATH_KINDS:
        argument = os.path.normpath(argument)  # ./bundles/x/ and bundles/x name one planner
    if kind == "bundle" and not Path(argument).is_dir():
        what = "is a file, not a bundle folder" if Path(argument).exists() else "no such folder"
        raise PlannerSpecError(f"bundle:{argument}: {what}")
    if kind == "bundle" and not (Path(argument) / "manifest.json").is_file():
        raise PlannerSpecError(f"bundle:{argument}: no manifest.json in that folder")
    if kind == "checkpoint" and not Path(argument).is_file():
        raise PlannerSpecError(f"checkpoint:{argument}: no such file")
    if kind == "url":
        from urllib.parse import urlparse

        parsed = urlparse(argument)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise PlannerSpecError(f"url:{argument}: not an http(s)://HOST:PORT URL")
    return PlannerSpec(kind, argument)


class _Kinematic:
    needs_sensors = False

    def __init__(self, kind: str, config: ScoringConfig):
        from artemis.world.scoring.planners import builtin_planner

        self.name = kind
        self._planner = builtin_planner(kind, config)

    def plan(self, query: PlanQuery) -> np.ndarray:
        return self._planner.plan(query.scene, None)  # these read the ego status only


class _LogReplay:
    name = "log-replay"
    needs_sensors = False

    def plan(self, query: PlanQuery) -> np.ndarray:
        if query.expert_future is None:
            raise ValueError("log replay needs the logged future")
        return to_local(query.state[[X, Y, HEADING]], query.expert_future)


class _PDMClosed:
    name = "pdm-closed"
    needs_sensors = False

    def plan(self, query: PlanQuery) -> np.ndarray:
        if query.pdm_plan is None:
            raise ValueError("PDM-Closed needs the privileged world state")
        return query.pdm_plan()


@dataclass
class _BatchPlanner:
    """A planner of ``artemis eval`` (scenes -> [B, 8, 3]) asked one scene at a time."""

    name: str
    plan_scenes: Callable[[list[Scene]], np.ndarray]
    needs_sensors: bool = True
    closers: list[Callable[[], Any]] = field(default_factory=list)

    def plan(self, query: PlanQuery) -> np.ndarray:
        return np.asarray(self.plan_scenes([query.scene])[0], dtype=np.float64)

    def close(self) -> None:
        for close in self.closers:
            close()


def build_planner(
    spec: PlannerSpec,
    data_root: Path,
    split: str,
    api_key: str | None = None,
    timeout_s: float = 30.0,
) -> ClosedLoopPlanner:
    """The planner of a checked spec; ``expert`` has none (the world drives)."""
    from artemis import evaluate

    if spec.kind == "expert":
        raise ValueError("the expert is the world's driver, not a planner")
    if spec.kind in KINEMATIC:
        return _Kinematic(spec.kind, ScoringConfig())
    if spec.kind == "log-replay":
        return _LogReplay()
    if spec.kind == "pdm-closed":
        return _PDMClosed()
    if spec.kind == "ego-mlp":
        plan, name = evaluate.ego_mlp_planner(data_root, spec.argument or split)
        return _BatchPlanner(name, plan, needs_sensors=False)
    if spec.kind == "bundle":
        plan, name = evaluate.bundle_planner(Path(spec.argument))
        return _BatchPlanner(name, plan)
    if spec.kind == "checkpoint":
        plan, name = evaluate.checkpoint_planner(Path(spec.argument))
        return _BatchPlanner(name, plan)
    from artemis_client import ArtemisClient

    stack = contextlib.ExitStack()
    client = stack.enter_context(ArtemisClient(spec.argument, api_key=api_key, timeout_s=timeout_s))
    plan, name = evaluate.url_planner(client)
    return _BatchPlanner(name, plan, closers=[stack.close])
