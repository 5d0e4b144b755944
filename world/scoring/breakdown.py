"""Scores broken down by scenario: per layout, manoeuvre and event, the tokens, PDMS, EPDMS and
every sub-metric, from the rows of an evaluation and the split's scenario sidecars."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from artemis.world.scenarios import groups, read_scenarios, token_scenarios
from artemis.world.scoring.evaluate import EPDMS_TABLE, PDMS_TABLE, nan_to_none, summarize
from artemis.world.tokens import list_tokens

BY_SCENARIO_JSON = "by_scenario.json"


class NoScenarioLabels(ValueError):
    """The split has no scenario sidecars (data of another source, or an older world)."""


def split_token_labels(data_root: Path, split: str, scene_filter: Any) -> dict[str, dict]:
    """Scenario labels of every token of the split (from ``scenarios/<split>/*.json``)."""
    labels = read_scenarios(data_root, split)
    if not labels:
        raise NoScenarioLabels(
            f"split {split!r} under {data_root} has no scenario labels "
            f"(scenarios/{split}/<log>.json, written by `artemis world generate`)"
        )
    frames = {
        row.token: (row.log, row.frame) for row in list_tokens(data_root, split, scene_filter)
    }
    return token_scenarios(labels, frames)


def breakdown(
    rows: Sequence[Mapping[str, Any]], per_token: Mapping[str, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One entry per (dimension, value) that occurs: its token count and the score means."""
    by_token = {r["token"]: r for r in rows}
    out = []
    for (dimension, value), tokens in groups(
        {t: labels for t, labels in per_token.items() if t in by_token}
    ).items():
        summary = summarize([by_token[t] for t in tokens])
        out.append(
            {
                "dimension": dimension,
                "value": value,
                "tokens": summary["tokens"],
                "valid": summary["valid"],
                "means": summary["means"],
            }
        )
    return out


def breakdown_table(entries: Sequence[Mapping[str, Any]]) -> str:
    """A fixed-width table, percent with one decimal: PDMS sub-metrics, then EPDMS ones."""
    columns = [
        *((f"{n}", k) for n, k in PDMS_TABLE),
        *((f"e{n}" if n != "EPDMS" else n, k) for n, k in EPDMS_TABLE),
    ]
    header = f"{'scenario':<30} {'tokens':>6} " + " ".join(f"{n:>6}" for n, _ in columns)
    lines = [header]
    for entry in entries:
        name = f"{entry['dimension']}={entry['value']}"
        values = " ".join(_percent(entry["means"][k]) for _, k in columns)
        lines.append(f"{name:<30} {entry['valid']:>6} {values}")
    return "\n".join(lines)


def write_breakdown(out_dir: Path, entries: Sequence[Mapping[str, Any]], meta: dict) -> Path:
    path = Path(out_dir) / BY_SCENARIO_JSON
    clean = [{**e, "means": {k: nan_to_none(v) for k, v in e["means"].items()}} for e in entries]
    path.write_text(json.dumps({**meta, "groups": clean}, indent=1))
    return path


def _percent(value: float) -> str:
    return f"{'–':>6}" if value != value else f"{100 * value:6.1f}"
