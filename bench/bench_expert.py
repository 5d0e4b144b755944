"""How well the synthetic world's expert drives: the human planner scored *unfiltered*.

The expert is the teacher; the human penalty filter of EPDMS hides its faults from the human's
own score, so this scores the logged future with the filter off. Per seed, a split of
``--logs`` logs (no sensors) is generated and scored: unfiltered DAC, lane keeping (LK),
at-fault collisions (NC), traffic lights (TLC), the failing tokens per log, and the human's
PDMS and filtered EPDMS as `artemis eval` reports them. Goal (issue: the expert keeps the
rules): DAC ≥ 99.5 %, LK ≥ 99 %, no at-fault collision. Writes bench/results/expert.json.

    .venv/bin/python bench/bench_expert.py --seeds 4040 777 2025 --logs 40
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from results_io import emit, machine

from artemis.world.scoring.config import MetricConfig, ScoringConfig
from artemis.world.scoring.evaluate import evaluate
from artemis.world.scoring.planners import HumanPlanner
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

UNFILTERED = {
    "DAC": "pdms_drivable_area_compliance",
    "LK": "lane_keeping",
    "NC": "pdms_no_at_fault_collisions",
    "TLC": "traffic_light_compliance",
    "DDC": "driving_direction_compliance",
}
SPLIT = "expert"


def score_seed(root: Path, seed: int, logs: int, world: WorldConfig, workers: int) -> dict:
    list(generate_split(root, SPLIT, logs, seed, world, workers=workers, sensors=False))
    unfiltered = ScoringConfig(metrics=MetricConfig(human_penalty_filter=False))
    raw = evaluate(
        root, SPLIT, HumanPlanner(unfiltered), config=unfiltered, workers=workers, progress=False
    )
    filtered = evaluate(root, SPLIT, HumanPlanner(ScoringConfig()), workers=workers, progress=False)
    rows = [r for r in raw.rows if r["valid"]]
    entry: dict[str, Any] = {"seed": seed, "logs": logs, "tokens": len(rows)}
    for name, key in UNFILTERED.items():
        bad = [r for r in rows if r[key] < 1]
        entry[name] = {
            "share_ok": 1 - len(bad) / len(rows),
            "failing_tokens": len(bad),
            "by_log": dict(Counter(r["log_name"] for r in bad)),
        }
    means = filtered.summary["means"]
    entry["human_pdms"] = means["pdms"]
    entry["human_epdms_filtered"] = means["score"]
    entry["human_epdms_unfiltered"] = raw.summary["means"]["score"]
    entry["human_ep"] = means["pdms_ego_progress"]
    entry["human_comfort"] = means["pdms_comfort"]
    return entry


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[4040, 777, 2025])
    p.add_argument("--logs", type=int, default=40)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--ego-lateral", type=float, default=None, help="EgoConfig.max_lateral_accel")
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "expert.json")
    args = p.parse_args()
    world = WorldConfig()
    if args.ego_lateral is not None:
        world = replace(world, ego=replace(world.ego, max_lateral_accel=args.ego_lateral))
    result: dict[str, Any] = {
        "what": "the human planner (the expert's logged future) scored with the human filter off",
        "command": "python bench/bench_expert.py --seeds "
        + " ".join(map(str, args.seeds))
        + f" --logs {args.logs}"
        + (f" --ego-lateral {args.ego_lateral}" if args.ego_lateral is not None else ""),
        "ego_max_lateral_accel": world.ego.max_lateral_accel,
        "machine": machine(),
        "seeds": [],
    }
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            entry = score_seed(Path(tmp), seed, args.logs, world, args.workers)
        result["seeds"].append(entry)
        print(
            f"seed {seed}: DAC {100 * entry['DAC']['share_ok']:.2f} % "
            f"LK {100 * entry['LK']['share_ok']:.2f} % NC {100 * entry['NC']['share_ok']:.2f} %",
            file=sys.stderr,
        )
    emit(result, args.out)


if __name__ == "__main__":
    main()
