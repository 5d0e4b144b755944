"""Per-token, per-sub-metric comparison of our scores with the official devkit's, for
``scripts/agreement_sweep.py``: the max absolute difference per sub-metric and every mismatch.

Scores are ``{token: {column: value}}`` with NaN (or None) where a column has no value (EC
without a previous frame). Two values agree when both are NaN or they differ by at most the
tolerance; a token scored by one side only is a mismatch of its ``valid`` column.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

EPDMS = (
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "traffic_light_compliance",
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
    "two_frame_extended_comfort",
    "score",
)
# PDMS v1.1's NC and DAC are the unfiltered v2 ones (v1.1 has no human filter); its EP, TTC and
# C differ from v2's and navsim 2.0 (the devkit here) has no code computing them.
PDMS_V1_PAIRS = {
    "pdms_no_at_fault_collisions": "no_at_fault_collisions",
    "pdms_drivable_area_compliance": "drivable_area_compliance",
}
PDMS_V1_UNCHECKED = (
    "pdms_ego_progress",
    "pdms_time_to_collision_within_bound",
    "pdms_comfort",
    "pdms",
)


def _value(value: Any) -> float:
    return math.nan if value is None else float(value)


def compare(
    ours: Mapping[str, Mapping[str, Any]],
    official: Mapping[str, Mapping[str, Any]],
    pairs: Mapping[str, str],
    tolerance: float,
    tokens: Iterable[str] | None = None,
) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """Max |ours − official| per our column (``pairs``: our column → official column) over
    ``tokens`` (default: both sides' tokens), and the mismatches
    ``{token, metric, ours, official}``. A NaN on one side only counts as an infinite difference.
    """
    wanted = sorted(set(ours) | set(official)) if tokens is None else list(tokens)
    worst = dict.fromkeys(pairs, 0.0)
    mismatches: list[dict[str, Any]] = []
    for token in wanted:
        mine, theirs = ours.get(token), official.get(token)
        if mine is None or theirs is None:
            mismatches.append(
                {
                    "token": token,
                    "metric": "valid",
                    "ours": mine is not None,
                    "official": theirs is not None,
                }
            )
            continue
        for column, other in pairs.items():
            a, b = _value(mine[column]), _value(theirs[other])
            if math.isnan(a) and math.isnan(b):
                continue
            diff = math.inf if math.isnan(a) or math.isnan(b) else abs(a - b)
            worst[column] = max(worst[column], diff)
            if diff > tolerance:
                mismatches.append(
                    {"token": token, "metric": column, "ours": _json(a), "official": _json(b)}
                )
    return {k: _json(v) for k, v in worst.items()}, mismatches


def merge_worst(into: dict[str, float | None], worst: Mapping[str, float | None]) -> None:
    """Fold one comparison's max differences into a running max (None is an infinite one)."""
    for key, value in worst.items():
        value = math.inf if value is None else value
        current = into.get(key, 0.0)
        current = math.inf if current is None else current
        into[key] = _json(max(current, value))


def _json(value: float) -> float | None:
    """NaN and infinity as JSON's null (they cannot be written as numbers)."""
    return None if math.isnan(value) or math.isinf(value) else value
