"""How far each planner's plan is from the human's sideways, by layout: where a plan under-steers.

Reads the planned poses of ``artemis eval`` folders (``results.json``) and the split's logged
futures, and prints, per road layout of the scenario labels and per planner, the mean absolute
lateral (y, ego frame) error at 2 s and 4 s and the mean ratio of planned to human lateral
offset at 4 s over the tokens where the human moves sideways by at least 1 m (1.0 = as much as
the human, below 1 = under-steering).

    python scripts/lateral_errors.py --data DATA --split val-large \
        --eval artemis=EVAL/artemis --eval ctrv=EVAL/ctrv --out lateral.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.breakdown import split_token_labels
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER

HORIZONS_S = (2.0, 4.0)
MIN_OFFSET_M = 1.0
SCORING = ScoringConfig()


def planned_poses(eval_dir: Path) -> dict[str, np.ndarray]:
    tokens = json.loads((eval_dir / "results.json").read_text())["tokens"]
    return {t: np.asarray(row["trajectory"], dtype=float) for t, row in tokens.items()}


def pose_index(horizon_s: float) -> int:
    return round(horizon_s / SCORING.trajectory_interval) - 1


def lateral_errors(
    human: dict[str, np.ndarray], plans: dict[str, np.ndarray], tokens: list[str]
) -> dict[str, float]:
    """Mean |Δy| at each horizon and the mean planned/human y ratio at the last one."""
    out: dict[str, float] = {"tokens": len(tokens)}
    for horizon in HORIZONS_S:
        i = pose_index(horizon)
        out[f"abs_dy_{horizon:g}s_m"] = float(
            np.mean([abs(plans[t][i, 1] - human[t][i, 1]) for t in tokens])
        )
    last = pose_index(HORIZONS_S[-1])
    turning = [t for t in tokens if abs(human[t][last, 1]) >= MIN_OFFSET_M]
    out["turning_tokens"] = len(turning)
    if turning:
        ratios = [plans[t][last, 1] / human[t][last, 1] for t in turning]
        out[f"dy_ratio_{HORIZONS_S[-1]:g}s"] = float(np.mean(ratios))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--eval", action="append", required=True, help="NAME=EVAL_DIR (repeatable)")
    p.add_argument("--out", type=Path, help="write the figures as JSON")
    args = p.parse_args(argv)
    evals = dict(spec.split("=", 1) for spec in args.eval)
    plans = {name: planned_poses(Path(folder)) for name, folder in evals.items()}
    labels = split_token_labels(args.data, args.split, NAVTEST_FILTER)
    tokens = sorted(set.intersection(*(set(p) for p in plans.values())))
    loader = SceneLoader(args.data, args.split, NAVTEST_FILTER)
    human = {t: loader.get_scene(t).ego_future_trajectory(SCORING.trajectory_poses) for t in tokens}
    layouts = sorted({labels[t]["layout"] for t in tokens})
    result: dict[str, dict[str, dict[str, float]]] = {}
    for layout in [*layouts, "all"]:
        subset = [t for t in tokens if layout == "all" or labels[t]["layout"] == layout]
        result[layout] = {name: lateral_errors(human, plan, subset) for name, plan in plans.items()}
    header = f"{'layout':<12}{'planner':<16}{'tokens':>7}"
    print(header + f"{'|dy| 2 s':>10}{'|dy| 4 s':>10}{'ratio 4 s':>11}")
    for layout, rows in result.items():
        for name, row in rows.items():
            ratio = row.get("dy_ratio_4s", float("nan"))
            print(
                f"{layout:<12}{name:<16}{row['tokens']:>7}{row['abs_dy_2s_m']:>10.2f}"
                f"{row['abs_dy_4s_m']:>10.2f}{ratio:>11.2f}"
            )
    if args.out is not None:
        meta = {"data": str(args.data), "split": args.split, "evals": evals}
        args.out.write_text(json.dumps({**meta, "by_layout": result}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
