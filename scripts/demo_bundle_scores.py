"""Collect the demo bundle's held-out figures into one flat JSON for ``artemis export --scores``.

Open loop: the run's last validation record, and the ADE/FDE of the evaluated checkpoint
(``artemis`` eval folder) beside the constant-velocity baseline's on the same cached samples. Closed form: PDMS and
EPDMS (``artemis eval`` summaries) of ARTEMIS, constant velocity and the human trajectory.

    python scripts/demo_bundle_scores.py --run RUN --cache CACHE --split test \
        --eval artemis=EVAL/artemis --eval constant_velocity=EVAL/cv --out scores.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from artemis.core.config import STATUS_VELOCITY
from artemis.model.config import ArtemisConfig
from artemis.model.data.dataset import CachedDataset


def open_loop_errors(
    cache: Path, split: str, config: ArtemisConfig, artemis_eval: Path | None
) -> dict[str, float]:
    """ADE/FDE on the cached targets of NAVSIM's constant-velocity plan (x = (i+1)·Δt·|v|,
    y = 0) and, given its ``artemis eval`` folder, of the evaluated ARTEMIS checkpoint."""
    dataset = CachedDataset(cache, split, config.features)
    trajectory = config.features.trajectory
    times = (np.arange(trajectory.num_poses) + 1) * trajectory.interval_s
    planned = {}
    if artemis_eval is not None:
        tokens = json.loads((artemis_eval / "results.json").read_text())["tokens"]
        planned = {token: np.asarray(row["trajectory"]) for token, row in tokens.items()}
    errors: dict[str, list[np.ndarray]] = {"cv": [], "artemis": []}
    for i in range(len(dataset)):
        sample = dataset[i]
        speed = float(np.linalg.norm(sample["status"][STATUS_VELOCITY].numpy()))
        target = sample["trajectory"].numpy()[:, :2]
        plan = np.stack([times * speed, np.zeros_like(times)], axis=1)
        errors["cv"].append(np.linalg.norm(plan - target, axis=1))
        if planned:
            errors["artemis"].append(
                np.linalg.norm(planned[sample["token"]][:, :2] - target, axis=1)
            )
    scores = {}
    for name, rows in errors.items():
        if rows:
            stacked = np.stack(rows)
            scores[f"{name}_ade_m"] = float(stacked.mean())
            scores[f"{name}_fde_m"] = float(stacked[:, -1].mean())
    return scores


def final_validation(run: Path) -> dict[str, float]:
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    validation = [r for r in records if r.get("kind") == "val"]
    if not validation:
        raise SystemExit(f"{run}/metrics.jsonl has no validation record")
    last = validation[-1]
    return {
        "val_l1": last["l1"],
        "val_ade_m": last["ade"],
        "val_fde_m": last["fde"],
        "val_step": float(last["step"]),
    }


def eval_scores(name: str, folder: Path, submetrics: bool = False) -> dict[str, float]:
    """PDMS and EPDMS of one ``artemis eval`` folder; with ``submetrics`` every mean (the
    sub-metrics say where the planner loses points)."""
    means = json.loads((folder / "summary.json").read_text())["means"]
    scores = {f"{name}_pdms": float(means["pdms"]), f"{name}_epdms": float(means["score"])}
    if submetrics:
        scores |= {f"{name}_{k}": float(v) for k, v in means.items() if k not in ("pdms", "score")}
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--eval", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    config = ArtemisConfig.load(args.run / "config.json")
    evals = dict(item.split("=", 1) for item in args.eval)
    artemis_eval = Path(evals["artemis"]) if "artemis" in evals else None
    scores = final_validation(args.run) | open_loop_errors(
        args.cache, args.split, config, artemis_eval
    )
    for name, folder in evals.items():
        scores |= eval_scores(name, Path(folder), submetrics=name == "artemis")
    args.out.write_text(json.dumps(scores, indent=2) + "\n")
    print(json.dumps(scores, indent=2))


if __name__ == "__main__":
    main()
