"""Scenario labels of a log, in a sidecar file beside the NAVSIM files (the format stays untouched).

``<root>/scenarios/<split>/<log_name>.json`` holds one log's label: its road ``layout``, the
ego's ``manoeuvre`` and, per event, the frame indices where it is active. navsim lists every
file under ``navsim_logs/<split>/`` as a log, so the sidecars live in a folder of their own.
The synthetic world writes them (``world/synthetic/scenario_labels.py``); data of another source
simply has none. A token's labels are its log's layout and manoeuvre, and the events active
from its current frame to the end of its future horizon.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artemis.world.layouts import LAYOUTS

SCENARIO_DIR = "scenarios"
FORMAT = 1
MANOEUVRES: tuple[str, ...] = ("left", "right", "straight", "lane_change", "merge")
EVENTS: tuple[str, ...] = (
    "red_light",
    "stop_line",
    "pedestrian_crossing",
    "lead_vehicle_braking",
    "static_obstacle",
    "cut_in",
)
#: Frames a token's labels look ahead: navtest's 8 future poses at 2 Hz (4 s).
FUTURE_FRAMES = 8
#: Frames a closed-loop rollout drives from its start: nuPlan's 15 s at 2 Hz.
CLOSED_LOOP_HORIZON_FRAMES = 30


class ScenarioError(ValueError):
    """A sidecar is missing a field or holds an unknown label; the message names the file."""


@dataclass(frozen=True)
class ScenarioLabel:
    """One log's scenario: layout, manoeuvre, and the frame indices of every event.

    ``start_manoeuvres`` (frame index → manoeuvre) labels a closed-loop start by the stretch a
    rollout from that frame drives (:data:`CLOSED_LOOP_HORIZON_FRAMES`), which runs past the
    log's end and so can hold a junction the log's own ``manoeuvre`` never reaches (or start
    after the one it turns at). Sidecars written before it have none: their starts take the
    log's manoeuvre."""

    log_name: str
    layout: str
    manoeuvre: str
    events: dict[str, list[int]] = field(default_factory=dict)
    start_manoeuvres: dict[int, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ScenarioError(f"{self.log_name}: layout {self.layout!r} not in {LAYOUTS}")
        for manoeuvre in (self.manoeuvre, *self.start_manoeuvres.values()):
            if manoeuvre not in MANOEUVRES:
                raise ScenarioError(f"{self.log_name}: manoeuvre {manoeuvre!r} not in {MANOEUVRES}")
        unknown = sorted(set(self.events) - set(EVENTS))
        if unknown:
            raise ScenarioError(f"{self.log_name}: unknown events {unknown}; known {EVENTS}")

    def events_between(self, first: int, last: int) -> tuple[str, ...]:
        """Events active at any frame in ``[first, last]``, in :data:`EVENTS` order."""
        return tuple(e for e in EVENTS if any(first <= k <= last for k in self.events.get(e, ())))

    def token_labels(self, frame_index: int) -> dict[str, Any]:
        """The labels of the token whose current frame is ``frame_index``."""
        return {
            "layout": self.layout,
            "manoeuvre": self.manoeuvre,
            "events": list(self.events_between(frame_index, frame_index + FUTURE_FRAMES)),
        }


def scenario_path(data_root: Path, split: str, log_name: str) -> Path:
    return Path(data_root) / SCENARIO_DIR / split / f"{log_name}.json"


def write_scenario(data_root: Path, split: str, label: ScenarioLabel) -> Path:
    path = scenario_path(data_root, split, label.log_name)
    path.parent.mkdir(parents=True, exist_ok=True)
    events = {e: sorted(label.events.get(e, [])) for e in EVENTS}
    path.write_text(json.dumps({"format": FORMAT, **asdict(label), "events": events}, indent=1))
    return path


def read_scenario(path: Path) -> ScenarioLabel:
    try:
        data = json.loads(Path(path).read_text())
        if data.get("format") != FORMAT:
            raise ScenarioError(f"{path}: format {data.get('format')!r}, expected {FORMAT}")
        return ScenarioLabel(
            data["log_name"],
            data["layout"],
            data["manoeuvre"],
            {e: [int(k) for k in v] for e, v in data["events"].items()},
            {int(k): str(v) for k, v in data.get("start_manoeuvres", {}).items()},
        )
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise ScenarioError(f"{path}: not a scenario label ({type(exc).__name__}: {exc})") from exc


def read_scenarios(data_root: Path, split: str) -> dict[str, ScenarioLabel]:
    """Every sidecar of a split, by log name (empty when the split has none)."""
    folder = Path(data_root) / SCENARIO_DIR / split
    if not folder.is_dir():
        return {}
    return {p.stem: read_scenario(p) for p in sorted(folder.glob("*.json"))}


def token_scenarios(
    labels: Mapping[str, ScenarioLabel], frames: Mapping[str, tuple[str, int]]
) -> dict[str, dict[str, Any]]:
    """Labels per token from ``frames`` {token: (log_name, current frame index)}; tokens of
    logs without a sidecar are left out."""
    return {
        token: labels[log].token_labels(index)
        for token, (log, index) in frames.items()
        if log in labels
    }


def groups(per_token: Mapping[str, Mapping[str, Any]]) -> dict[tuple[str, str], list[str]]:
    """Tokens per (dimension, value): every layout, manoeuvre and event that occurs."""
    out: dict[tuple[str, str], list[str]] = {}
    for token, labels in per_token.items():
        out.setdefault(("layout", labels["layout"]), []).append(token)
        out.setdefault(("manoeuvre", labels["manoeuvre"]), []).append(token)
        for event in labels["events"]:
            out.setdefault(("event", event), []).append(token)
        if not labels["events"]:
            out.setdefault(("event", "none"), []).append(token)
    order = {
        "layout": list(LAYOUTS),
        "manoeuvre": list(MANOEUVRES),
        "event": [*EVENTS, "none"],
    }
    return dict(
        sorted(
            out.items(),
            key=lambda kv: (list(order).index(kv[0][0]), order[kv[0][0]].index(kv[0][1])),
        )
    )


def mix_counts(labels: Sequence[ScenarioLabel]) -> dict[str, dict[str, int]]:
    """How many logs have each layout, manoeuvre and event: a split's scenario mix."""
    counts: dict[str, dict[str, int]] = {
        "layout": dict.fromkeys(LAYOUTS, 0),
        "manoeuvre": dict.fromkeys(MANOEUVRES, 0),
        "event": dict.fromkeys(EVENTS, 0),
    }
    for label in labels:
        counts["layout"][label.layout] += 1
        counts["manoeuvre"][label.manoeuvre] += 1
        for event in EVENTS:
            counts["event"][event] += bool(label.events.get(event))
    return counts


#: NAVSIM's history: the current frame and 3 before it (1.5 s at 2 Hz).
HISTORY_FRAMES = 3
#: navtest's scene filter: a scored scene keeps 10 logged frames ahead (5 s at 2 Hz), so a
#: closed-loop start must too to have an open-loop score on the same frame.
SCORED_FUTURE_FRAMES = 10


@dataclass(frozen=True)
class ClosedLoopScenario:
    """A closed-loop start: frame ``start_frame`` of a labelled log, a scored navtest token (its
    1.5 s of history and 5 s of future lie inside the log), so open and closed loop can be
    compared on the same start."""

    log_name: str
    start_frame: int
    token: str
    layout: str
    manoeuvre: str
    events: tuple[str, ...]
    map_location: str = ""

    @property
    def scenario_id(self) -> str:
        return f"{self.log_name}@{self.start_frame:03d}"

    @property
    def stratum(self) -> tuple[str, str]:
        return self.layout, self.manoeuvre


def closed_loop_scenarios(
    labels: Mapping[str, ScenarioLabel],
    frame_tokens: Mapping[str, Sequence[str]],
    stride: int = 10,
    horizon_frames: int = CLOSED_LOOP_HORIZON_FRAMES,
    locations: Mapping[str, str] | None = None,
) -> list[ClosedLoopScenario]:
    """Every start of every labelled log: frames ``HISTORY_FRAMES``, ``+stride``, ... that keep
    :data:`SCORED_FUTURE_FRAMES` logged frames ahead. ``frame_tokens`` is each log's frame tokens in
    order, ``locations`` its map location; events are those active over ``horizon_frames``
    (15 s at 2 Hz by default)."""
    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    out = []
    for log_name in sorted(labels):
        label, tokens = labels[log_name], frame_tokens.get(log_name, ())
        for start in range(HISTORY_FRAMES, len(tokens) - SCORED_FUTURE_FRAMES, stride):
            events = label.events_between(start, start + horizon_frames)
            out.append(
                ClosedLoopScenario(
                    log_name,
                    start,
                    tokens[start],
                    label.layout,
                    label.start_manoeuvres.get(start, label.manoeuvre),
                    events,
                    (locations or {}).get(log_name, ""),
                )
            )
    return out


def stratified_draw(
    scenarios: Sequence[ClosedLoopScenario],
    count: int,
    seed: int = 0,
    layout_weights: Mapping[str, float] | None = None,
) -> list[ClosedLoopScenario]:
    """``count`` scenarios in a fixed mix: the layouts by ``layout_weights`` (equal by default),
    each layout's share split equally over its manoeuvres, quotas by largest remainder over the
    strata present, drawn without replacement by ``seed``. A stratum with fewer scenarios than
    its quota gives all it has and the rest goes to the others by the same rule. Sorted by id."""
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    by_stratum: dict[tuple[str, str], list[ClosedLoopScenario]] = {}
    for scenario in sorted(scenarios, key=lambda s: s.scenario_id):
        by_stratum.setdefault(scenario.stratum, []).append(scenario)
    weights = dict.fromkeys(LAYOUTS, 1.0) if layout_weights is None else dict(layout_weights)
    unknown = sorted(set(weights) - set(LAYOUTS))
    if unknown:
        raise ValueError(f"unknown layouts {unknown}; known {LAYOUTS}")
    manoeuvres: dict[str, int] = {}
    for layout, _ in by_stratum:
        manoeuvres[layout] = manoeuvres.get(layout, 0) + 1
    share = {
        stratum: weights.get(stratum[0], 0.0) / manoeuvres[stratum[0]] for stratum in by_stratum
    }
    rng = np.random.default_rng(seed)
    pools = {k: [v[i] for i in rng.permutation(len(v))] for k, v in sorted(by_stratum.items())}
    quota = dict.fromkeys(pools, 0)
    left = min(count, sum(len(p) for p in pools.values()))
    while left > 0:
        open_ = [k for k in pools if quota[k] < len(pools[k]) and share[k] > 0]
        if not open_:
            break
        total = sum(share[k] for k in open_)
        exact = {k: left * share[k] / total for k in open_}
        grant = {k: min(int(exact[k]), len(pools[k]) - quota[k]) for k in open_}
        if sum(grant.values()) == 0:
            best = max(open_, key=lambda k: (exact[k] - int(exact[k]), share[k], k))
            grant[best] = 1
        for k, g in grant.items():
            quota[k] += g
        left -= sum(grant.values())
    chosen = [s for k, pool in pools.items() for s in pool[: quota[k]]]
    return sorted(chosen, key=lambda s: s.scenario_id)


def list_closed_loop(
    data_root: Path, split: str, stride: int = 10, horizon_frames: int = CLOSED_LOOP_HORIZON_FRAMES
) -> list[ClosedLoopScenario]:
    """The closed-loop starts of a split's labelled logs (:func:`closed_loop_scenarios`); a
    split without sidecars has none."""
    from artemis.world.navsim.logs import list_logs, load_log

    labels = read_scenarios(data_root, split)
    tokens, locations = {}, {}
    for path in list_logs(data_root, split):
        if path.stem in labels:
            frames = load_log(path)
            tokens[path.stem] = [str(frame["token"]) for frame in frames]
            locations[path.stem] = str(frames[0]["map_location"]) if frames else ""
    return closed_loop_scenarios(labels, tokens, stride, horizon_frames, locations)
