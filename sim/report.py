"""A run's summary: CLS-NR and CLS-R with bootstrap intervals over scenarios, the score by
layout and manoeuvre, the failures, and where the wall time went."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

BOOTSTRAP_RESAMPLES = 2000
TRAFFIC_NAMES = {"non_reactive": "CLS-NR", "reactive": "CLS-R"}
#: The planner calls (1-based) at which the drift curve is read.
DRIFT_CALLS = (1, 5, 10, 20)
#: Road kinds of the drift curve by scenario layout; ``all`` takes every scenario.
DRIFT_ROADS = {"straight": ("straight",), "curved": ("curve",)}


def bootstrap_mean(
    values: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> dict[str, float]:
    """Mean with a 95 % percentile-bootstrap interval over the values (scenarios)."""
    x = np.asarray(values, dtype=np.float64)
    if len(x) == 0:
        return {"mean": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0}
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"mean": float(x.mean()), "low": float(low), "high": float(high), "n": len(x)}


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per traffic kind: the score over the scenarios that ran, by layout and manoeuvre."""
    out: dict[str, Any] = {"traffic": {}, "failed": []}
    for traffic, label in TRAFFIC_NAMES.items():
        ok = [r for r in rows if r["traffic"] == traffic and r["status"] == "ok"]
        failed = [r for r in rows if r["traffic"] == traffic and r["status"] != "ok"]
        if not ok and not failed:
            continue
        entry: dict[str, Any] = {
            "name": label,
            "score": bootstrap_mean([r["score"] for r in ok]),
            "scenarios": len(ok),
            "failed": len(failed),
        }
        for key in ("layout", "manoeuvre"):
            entry[f"by_{key}"] = by_group(ok, key)
        entry["per_scenario"] = per_scenario_summary([r["report"] for r in ok])
        entry["drift"] = drift_curves(ok)
        metric_names = sorted({m for r in ok for m in r["metrics"]})
        entry["metrics"] = {
            m: float(np.mean([r["metrics"][m] for r in ok if r["metrics"].get(m) is not None]))
            for m in metric_names
        }
        entry["throughput"] = throughput(ok)
        out["traffic"][traffic] = entry
        out["failed"] += [
            {"scenario_id": r["scenario_id"], "traffic": traffic, "reason": r["reason"]}
            for r in failed
        ]
    return out


def by_group(rows: Sequence[dict[str, Any]], key: str) -> dict[str, dict[str, float]]:
    """The score with its interval per value of ``key`` (``layout`` or ``manoeuvre``)."""
    groups: dict[str, list[float]] = {}
    for r in rows:
        groups.setdefault(r[key], []).append(r["score"])
    return {k: bootstrap_mean(v) for k, v in sorted(groups.items())}


def per_scenario_summary(reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The rollouts' per-scenario reports summarised: mean route completion, the share with an
    at-fault collision, off the drivable area and through a red light, mean time off it, the
    median minimum TTC (over the scenarios that have one: none where nothing came near) and the
    median of the maximum |jerk|."""
    if not reports:
        return {}

    def column(key: str) -> np.ndarray:
        return np.array([np.nan if r[key] is None else r[key] for r in reports], dtype=np.float64)

    ttc = column("min_ttc_s")
    ttc = ttc[np.isfinite(ttc)]
    first_off = np.array(
        [r["first_off_drivable_s"] for r in reports if r.get("first_off_drivable_s") is not None]
    )
    sides = [r.get("off_side") for r in reports if r.get("first_off_drivable_s") is not None]
    return {
        "first_off_drivable_s_median": float(np.median(first_off)) if len(first_off) else None,
        "first_off_drivable_s_mean": float(first_off.mean()) if len(first_off) else None,
        "off_side_counts": {side: sides.count(side) for side in ("left", "right") if side in sides},
        "route_completion_mean": float(column("route_completion").mean()),
        "at_fault_collision_share": float((column("at_fault_collisions") > 0).mean()),
        "off_drivable_share": float((column("time_off_drivable_area_s") > 0).mean()),
        "time_off_drivable_area_s_mean": float(column("time_off_drivable_area_s").mean()),
        "red_light_run_share": float((column("red_light_runs") > 0).mean()),
        "min_ttc_s_median": float(np.median(ttc)) if len(ttc) else None,
        "max_abs_jerk_median": float(np.median(column("max_abs_jerk"))),
    }


def drift_curves(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """At the planner calls of :data:`DRIFT_CALLS`, over the rollouts that reached them: the mean
    and 90th percentile of the ego's |lateral offset| from its lane centre, the mean signed
    offset and |heading error|, and the planned 4-second pose's mean signed offset; per road kind
    (:data:`DRIFT_ROADS`) and over all. Rows without the lane frame are left out."""
    lanes = [(r["layout"], r["meta"]["lane_frame"]) for r in rows if "lane_frame" in r["meta"]]
    out: dict[str, Any] = {}
    groups = {"all": None, **DRIFT_ROADS}
    for road, layouts in groups.items():
        chosen = [lane for layout, lane in lanes if layouts is None or layout in layouts]
        curve = {}
        for call in DRIFT_CALLS:
            at = [lane for lane in chosen if len(lane["ego_offset_m"]) >= call]
            if not at:
                curve[str(call)] = {"n": 0}
                continue
            offset = np.array([lane["ego_offset_m"][call - 1] for lane in at])
            heading = np.array([lane["ego_heading_error_rad"][call - 1] for lane in at])
            plan = np.array([lane["plan_offset_m"][call - 1] for lane in at])
            curve[str(call)] = {
                "n": len(at),
                "abs_offset_m_mean": float(np.abs(offset).mean()),
                "abs_offset_m_p90": float(np.percentile(np.abs(offset), 90)),
                "offset_m_mean": float(offset.mean()),
                "abs_heading_error_deg_mean": float(np.degrees(np.abs(heading)).mean()),
                "plan_offset_m_mean": float(plan.mean()),
            }
        out[road] = {"scenarios": len(chosen), "calls": curve}
    return out


def throughput(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Simulated seconds per wall second of one worker, and the wall time by part."""
    simulated = sum(r["meta"]["simulated_s"] for r in rows)
    wall = sum(r["meta"]["wall_s"] for r in rows)
    parts: dict[str, float] = {}
    for r in rows:
        for part, seconds in r["meta"]["wall_s_by_part"].items():
            parts[part] = parts.get(part, 0.0) + seconds
    latencies = [x for r in rows for x in r.get("planner_call_wall_s", [])]
    return {
        "simulated_s": simulated,
        "wall_s": wall,
        "simulated_s_per_wall_s": simulated / wall if wall else float("nan"),
        "wall_share_by_part": {k: v / wall for k, v in parts.items()} if wall else {},
        "planner_calls": len(latencies),
        "planner_call_ms_p50": float(np.percentile(latencies, 50) * 1e3) if latencies else None,
        "planner_call_ms_p99": float(np.percentile(latencies, 99) * 1e3) if latencies else None,
    }


def summary_table(summary: dict[str, Any], title: str) -> str:
    lines = [title]
    for entry in summary["traffic"].values():
        s = entry["score"]
        lines.append(
            f"  {entry['name']:<6} {s['mean']:.3f} [{s['low']:.3f}, {s['high']:.3f}]  "
            f"{entry['scenarios']} scenarios, {entry['failed']} failed, "
            f"{entry['throughput']['simulated_s_per_wall_s']:.2f} sim s / wall s"
        )
        per = entry["per_scenario"]
        lines.append(
            f"         off road {per.get('off_drivable_share', float('nan')):.0%}, "
            f"at fault {per.get('at_fault_collision_share', float('nan')):.0%}, "
            f"route done {per.get('route_completion_mean', float('nan')):.0%}"
        )
        for road, drift in entry.get("drift", {}).items():
            calls = drift["calls"]
            cells = [
                f"{c}: {calls[c]['abs_offset_m_mean']:.2f}" if calls[c]["n"] else f"{c}: -"
                for c in calls
            ]
            lines.append(
                f"         |lane offset| m at call {', '.join(cells)} ({road}, "
                f"{drift['scenarios']} scenarios)"
            )
    for failure in summary["failed"][:10]:
        lines.append(
            f"  failed {failure['scenario_id']} ({failure['traffic']}): {failure['reason']}"
        )
    return "\n".join(lines)
