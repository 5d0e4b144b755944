"""How fast each teacher brings a displaced ego back to its lane centre through the scorer's
LQR tracker (docs/closed-loop.md, cause (d)): from starts of a split moved sideways by a fixed
offset, PDM-Closed with the devkit's lateral offsets, on its centreline only, and shaped into a
smooth rejoin (sim/teacher.py), each replanning at 2 Hz in reactive traffic.

    .venv/bin/python scripts/recovery_probe.py --data DATA --split cl-val --starts 12 --json OUT
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from artemis.sim.history import ScenarioRef
from artemis.sim.loop import LoopConfig, run_rollout
from artemis.sim.metrics import score_rollout
from artemis.sim.planners import PlannerSpec, build_planner
from artemis.sim.recovery import Perturbation, teacher_scoring
from artemis.sim.teacher import RejoinTeacher
from artemis.world.scenarios import list_closed_loop, stratified_draw
from artemis.world.scoring.config import ScoringConfig
from artemis.world.synthetic.live import LiveWorld

READ_AT_S = (1.0, 2.0, 3.0, 5.0)


def _teachers(root: Path, split: str) -> dict:
    base = ScoringConfig()
    centreline = teacher_scoring(())
    pdm = build_planner(PlannerSpec("pdm-closed"), root, split)
    return {
        "pdm-closed (devkit offsets -1, +1 m)": (pdm, base),
        "pdm-closed (centreline only)": (pdm, centreline),
        "pdm-closed-rejoin (3 s)": (RejoinTeacher(3.0), centreline),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", required=True)
    p.add_argument("--starts", type=int, default=12)
    p.add_argument("--offset-m", type=float, default=1.0)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    root = args.data.resolve()
    starts = stratified_draw(list_closed_loop(root, args.split, 10), args.starts, 0)
    loop = LoopConfig(horizon_s=5.0, replan_hz=2.0, traffic="reactive", cameras=())
    out: dict = {"offset_m": args.offset_m, "split": args.split, "starts": len(starts), "rows": {}}
    for name, (planner, scoring) in _teachers(root, args.split).items():
        table = {f"{t:g}": [] for t in READ_AT_S}
        off_road = 0
        for k, s in enumerate(starts):
            ref = ScenarioRef(str(root), args.split, s.log_name, s.start_frame, s.map_location)
            world = LiveWorld(root, args.split, s.log_name)
            world.run_to_frame(s.start_frame)
            sign = 1.0 if k % 2 == 0 else -1.0  # left and right in turn
            start = Perturbation(sign * args.offset_m, 0.0, 1.0).apply(world.ego_state())
            history = run_rollout(ref, planner, loop, name, scoring, start_state=start)
            offsets = history.meta["lane_frame"]["tick_offset_m"]
            off_road += score_rollout(history).report.off_drivable_departures > 0
            for t in READ_AT_S:
                i = min(round(t / 0.1), len(offsets) - 1)
                table[f"{t:g}"].append(abs(offsets[i]) / args.offset_m)
        row = {f"share_left_at_{t}s": float(np.mean(v)) for t, v in table.items()}
        row["rollouts_that_left_the_drivable_area"] = int(off_road)
        out["rows"][name] = row
        print(name, json.dumps(row))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
