"""Closed-loop runs against a baseline, paired over their common scenarios: how a training
change is judged (CLS on held-out scenarios, per kind of traffic).

    .venv/bin/python scripts/compare_runs.py BASELINE_RUN RUN [RUN ...] [--json OUT.json]

Each run folder is an ``artemis sim run`` output. For every run and traffic it prints the mean
score, the paired difference to the baseline with its bootstrap 95 % interval
(``artemis.sim.report.bootstrap_mean``) over the scenarios both ran, and the off-road share.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from artemis.sim.report import bootstrap_mean
from artemis.sim.runner import read_results

TRAFFIC_LABELS = {"non_reactive": "CLS-NR", "reactive": "CLS-R"}


def ok_rows(run: Path) -> dict[str, list[dict[str, Any]]]:
    """traffic → the run's successful rollout results."""
    out: dict[str, list[dict[str, Any]]] = {}
    for row in read_results(run):
        if row.get("status") == "ok":
            out.setdefault(row["traffic"], []).append(row)
    return out


def scores(rows: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, float]]:
    """traffic → scenario id → score."""
    return {t: {r["scenario_id"]: float(r["score"]) for r in rs} for t, rs in rows.items()}


def off_road_share(rows: list[dict[str, Any]]) -> float:
    off = [r["metrics"]["drivable_area_compliance"] < 1.0 for r in rows]
    return sum(off) / len(off) if off else float("nan")


def compare(baseline: Path, runs: list[Path]) -> dict[str, Any]:
    base = scores(ok_rows(baseline))
    result: dict[str, Any] = {"baseline": str(baseline), "runs": {}}
    for run in [baseline, *runs]:
        entry = {}
        rows = ok_rows(run)
        for traffic, by_scenario in scores(rows).items():
            common = sorted(set(by_scenario) & set(base.get(traffic, {})))
            entry[traffic] = {
                "mean": bootstrap_mean(list(by_scenario.values())),
                "paired_vs_baseline": bootstrap_mean(
                    [by_scenario[k] - base[traffic][k] for k in common]
                ),
                "scenarios": len(by_scenario),
                "common": len(common),
                "off_road_share": off_road_share(rows[traffic]),
            }
        result["runs"][str(run)] = entry
    return result


def _line(name: str, traffic: str, entry: dict[str, Any]) -> str:
    mean, diff = entry["mean"], entry["paired_vs_baseline"]
    return (
        f"{name:<40} {TRAFFIC_LABELS.get(traffic, traffic):<7} {mean['mean']:.3f} "
        f"[{mean['low']:.3f}, {mean['high']:.3f}]  paired {diff['mean']:+.3f} "
        f"[{diff['low']:+.3f}, {diff['high']:+.3f}] over {entry['common']}  "
        f"DAC < 1 in {entry['off_road_share']:.0%}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("baseline", type=Path, help="the run the others are compared with")
    p.add_argument("runs", type=Path, nargs="+", help="runs to compare")
    p.add_argument("--json", type=Path, help="write the comparison here")
    args = p.parse_args(argv)
    for run in [args.baseline, *args.runs]:
        if not (run / "rollouts").is_dir():
            p.error(f"{run}: not an artemis sim run folder (no rollouts/)")
    result = compare(args.baseline, args.runs)
    for run, entry in result["runs"].items():
        for traffic in sorted(entry):
            print(_line(Path(run).name, traffic, entry[traffic]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
