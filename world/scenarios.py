"""Scenario labels of a log, in a sidecar file beside the NAVSIM files (the format stays untouched).

``<root>/scenarios/<split>/<log_name>.json`` holds one log's label: its road ``layout``, the
ego's ``manoeuvre`` and, per event, the frame indices where it is active. navsim lists every
file under ``navsim_logs/<split>/`` as a log, so the sidecars live in a folder of their own.
The synthetic world writes them (``world/synthetic/scenario.py``); data of another source
simply has none. A token's labels are its log's layout and manoeuvre, and the events active
from its current frame to the end of its future horizon.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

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


class ScenarioError(ValueError):
    """A sidecar is missing a field or holds an unknown label; the message names the file."""


@dataclass(frozen=True)
class ScenarioLabel:
    """One log's scenario: layout, manoeuvre, and the frame indices of every event."""

    log_name: str
    layout: str
    manoeuvre: str
    events: dict[str, list[int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ScenarioError(f"{self.log_name}: layout {self.layout!r} not in {LAYOUTS}")
        if self.manoeuvre not in MANOEUVRES:
            raise ScenarioError(
                f"{self.log_name}: manoeuvre {self.manoeuvre!r} not in {MANOEUVRES}"
            )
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
