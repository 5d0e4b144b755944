"""What the serving speed-ups cost in accuracy, on held-out synthetic scenes.

Variants of one bundle, each planning every token of a synthetic test split:

* ``reference``: full-size JPEG decoding, every graph on onnxruntime's CPU provider in fp32
  (how the shipped model was trained and first served);
* ``draft``: JPEGs decoded at the DCT reduction the features need (``jpeg_draft``);
* ``perception_openvino_bf16``, ``all_openvino_bf16``, ``draft_perception_openvino_bf16``:
  execution plans on OpenVINO's bf16 path, where ``onnxruntime-openvino`` is installed;
* ``--variant NAME=BUNDLE``: another export of the same model (e.g. ``--decoder-precision
  int8``), full-size decoding, on the CPU provider (and with OpenVINO bf16 perception).

For each variant against the reference: the waypoint shift (mean and max, metres, refined
plan), the top-k routing agreement (per step, the set of selected experts), the feature
change of the camera input, and PDMS / EPDMS with the change in points (scored with the
project's scorer, which matches the official devkit). Usage:

    python bench/bench_serving_accuracy.py --bundle bundles/artemis-demo --logs 20 \\
        --out bench/results/serving_accuracy_demo.json
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from results_io import emit, machine

from artemis.core import features
from artemis.core.manifest import ExecutionPlan, ExecutionSpec
from artemis.service.execution import openvino_installed
from artemis.service.runtime import PlannerRuntime
from artemis.world.navsim.scene import SceneLoader
from artemis.world.scoring.config import ScoringConfig
from artemis.world.scoring.evaluate import NAVTEST_FILTER, evaluate, select_tokens
from artemis.world.scoring.planners import TrajectoriesPlanner
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split

SPLIT = "test"
BATCH = 8


def plan_split(
    runtime: PlannerRuntime, data: Path, tokens: list[str], draft: bool
) -> dict[str, Any]:
    """Trajectories, top-k and camera features of every token."""
    cfg = runtime.feature_config
    camera_cfg = replace(cfg.camera, jpeg_draft=draft)
    loader = SceneLoader(data, SPLIT, NAVTEST_FILTER)
    trajectories, topk, cameras = {}, {}, {}
    for start in range(0, len(tokens), BATCH):
        scenes = [loader.get_scene(t) for t in tokens[start : start + BATCH]]
        batch = []
        for scene in scenes:
            i = scene.current_index
            images = scene.camera_images(i, cfg.camera.cameras, camera_cfg)
            velocity, acceleration, command = scene.ego_status()
            points = np.asarray(scene.lidar_points(i), dtype=np.float32).T
            batch.append(
                (
                    features.stitch_cameras(images, camera_cfg),
                    features.lidar_bev(points, cfg.lidar),
                    features.ego_status(velocity, acceleration, command),
                )
            )
        arrays = [np.stack(column) for column in zip(*batch, strict=True)]
        result = runtime.plan(*arrays)
        for k, scene in enumerate(scenes):
            trajectories[scene.token] = np.asarray(result.trajectory[k], dtype=np.float64)
            topk[scene.token] = np.sort(result.topk_indices[k], axis=-1)
            cameras[scene.token] = arrays[0][k]
    return {"trajectories": trajectories, "topk": topk, "cameras": cameras}


def score(data: Path, trajectories: dict[str, np.ndarray], name: str, cache: Path, workers: int):
    cfg = ScoringConfig()
    planner = TrajectoriesPlanner(trajectories, cfg, source=name, name=name)
    tasks = select_tokens(data, SPLIT, NAVTEST_FILTER, None)
    result = evaluate(
        data, SPLIT, planner, None, cfg, NAVTEST_FILTER, cache, workers, None, tasks, False
    )
    return result.summary


def compare(variant: dict[str, Any], reference: dict[str, Any]) -> dict[str, Any]:
    tokens = sorted(reference["trajectories"])
    shift = np.stack(
        [
            np.linalg.norm(
                variant["trajectories"][t][:, :2] - reference["trajectories"][t][:, :2], axis=-1
            )
            for t in tokens
        ]
    )
    agree = np.stack([(variant["topk"][t] == reference["topk"][t]).all(-1) for t in tokens])
    camera = np.stack([np.abs(variant["cameras"][t] - reference["cameras"][t]) for t in tokens])
    return {
        "waypoint_shift_m": {
            "mean": float(shift.mean()),
            "max": float(shift.max()),
            "p95": float(np.percentile(shift, 95)),
        },
        "topk_agreement": float(agree.mean()),
        "camera_feature_abs_diff": {"mean": float(camera.mean()), "max": float(camera.max())},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, required=True)
    parser.add_argument("--data", type=Path, help="a NAVSIM-format root with a test split")
    parser.add_argument("--logs", type=int, default=20, help="logs to generate without --data")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--image-size", default="640x360")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=BUNDLE",
        help="another bundle of the same model (e.g. an int8 decoder export) to compare",
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    machine_start = machine()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            width, height = (int(v) for v in args.image_size.split("x"))
            world = WorldConfig()
            world = replace(
                world, sensors=replace(world.sensors, image_width=width, image_height=height)
            )
            data = Path(tmp) / "data"
            list(generate_split(data, SPLIT, args.logs, args.seed, world, workers=args.workers))
        tokens = [t for _, t in select_tokens(data, SPLIT, NAVTEST_FILTER, None)]
        cpu = ExecutionPlan()
        plans = {"reference": (args.bundle, cpu, False), "draft": (args.bundle, cpu, True)}
        if openvino_installed():
            ov_bf16 = ExecutionSpec(provider="openvino", precision="bf16")
            perception = ExecutionPlan(perception=ov_bf16)
            everything = ExecutionPlan(perception=ov_bf16, decoder=ov_bf16, refinement=ov_bf16)
            plans["perception_openvino_bf16"] = (args.bundle, perception, False)
            plans["all_openvino_bf16"] = (args.bundle, everything, False)
            plans["draft_perception_openvino_bf16"] = (args.bundle, perception, True)
        for item in args.variant:
            name, _, path = item.partition("=")
            plans[name] = (Path(path), cpu, False)
            if openvino_installed():
                plans[f"{name}_perception_openvino_bf16"] = (Path(path), perception, False)
        cache = Path(tmp) / "metric-cache"
        outputs, results = {}, {}
        for name, (bundle, plan, draft) in plans.items():
            runtime = PlannerRuntime(bundle, intra_op_threads=args.threads, plan=plan)
            outputs[name] = plan_split(runtime, data, tokens, draft)
            summary = score(data, outputs[name]["trajectories"], name, cache, args.workers)
            results[name] = {
                "bundle": str(bundle),
                "precision": runtime.manifest.precision.model_dump(),
                "execution": runtime.serving_info()["execution"],
                "jpeg_draft": draft,
                "pdms": summary["means"]["pdms"],
                "epdms": summary["means"]["score"],
                "means": summary["means"],
                "valid_tokens": summary["valid"],
            }
        for name in plans:
            if name != "reference":
                results[name]["against_reference"] = compare(outputs[name], outputs["reference"])
                for metric in ("pdms", "epdms"):
                    results[name]["against_reference"][f"{metric}_change_points"] = 100.0 * (
                        results[name][metric] - results["reference"][metric]
                    )
    result = {
        "benchmark": "accuracy of draft JPEG decoding and reduced-precision execution",
        "bundle": str(args.bundle),
        "data": str(args.data)
        if args.data
        else f"generated: {args.logs} logs, seed {args.seed}, {args.image_size}",
        "tokens": len(tokens),
        "machine": machine_start,
        "variants": results,
        "goal": "PDMS and EPDMS change ≤ 0.5 points, mean waypoint shift ≤ 0.05 m, top-k agreement ≥ 98 %",
    }
    emit(result, args.out)


if __name__ == "__main__":
    main()
