"""Perception precision: fp32 vs int8 QDQ vs bf16-weight bundles, side by side in one run.

For each config (default: ``demo`` and ``paper``) it exports one fp32 bundle (random seeded
weights, or ``--checkpoint``), derives the int8 variant (static QDQ calibrated on generated
synthetic scenes) and the bf16-weight variant from the same graphs, and then, on the held-out
synthetic test scenes:

* latency (onnxruntime CPU, ``--threads`` intra-op threads): the perception graph alone and
  the whole ``PlannerRuntime.plan`` (perception + 8 decoder steps + refinement), batch 1,
  variants interleaved round by round so all see the same machine load;
* trajectory change: mean / max displacement of each variant's waypoints from the PyTorch fp32
  model's (what quantization costs), and each variant's ADE against the scenes' logged future
  trajectory (meaningful with a trained ``--checkpoint``; with random weights only the change
  between variants means anything);
* routing agreement of the top-k indices with the PyTorch model.

Usage: ``python bench/bench_quantization.py [--configs demo paper] [--checkpoint C]
[--rounds 20] [--threads 1] [--out bench/results/quantization.json]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch
from results_io import emit, machine

from artemis.core import features
from artemis.core.manifest import Provenance
from artemis.export.build import (
    ExportOptions,
    export_bundle,
    model_from_checkpoint,
    read_checkpoint,
    reduce_perception_precision,
)
from artemis.export.bundle import write_manifest
from artemis.export.parity import calibrate_batchnorm, torch_reference
from artemis.export.quantize import QuantizationConfig
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import PRESETS, ArtemisConfig
from artemis.service.runtime import PlannerRuntime
from artemis.world.navsim.scene import SceneFilter, SceneLoader
from artemis.world.synthetic.config import WorldConfig
from artemis.world.synthetic.generate import generate_split
from artemis.world.targets import trajectory_target

RESULT = Path(__file__).resolve().parent / "results" / "quantization.json"
VARIANTS = ("fp32", "int8", "bf16")
CALIB_SEED, TEST_SEED, MODEL_SEED = 11, 12, 0


def synthetic_scenes(root: Path, split: str, seed: int, frames: int) -> SceneLoader:
    world = replace(WorldConfig(), frames_per_log=(frames, frames))
    list(generate_split(root, split, 1, seed, world))
    return SceneLoader(root, split, SceneFilter(num_future_frames=8, frame_interval=1))


def scene_features(loader: SceneLoader, config: ArtemisConfig, limit: int) -> list[dict]:
    cfg = config.features
    items = []
    for token in loader.tokens[:limit]:
        scene = loader.get_scene(token)
        i = scene.current_index
        images = {name: scene.camera_image(i, name) for name in cfg.camera.cameras}
        points = np.asarray(scene.lidar_points(i), dtype=np.float32).T
        items.append(
            {
                "camera": features.stitch_cameras(images, cfg.camera)[None],
                "lidar": features.lidar_bev(points, cfg.lidar)[None],
                "status": features.ego_status(*scene.ego_status())[None],
                "target": trajectory_target(scene, cfg),
            }
        )
    return items


def make_variant(fp32: Path, precision: str, model: ArtemisModel, calib: list[dict]) -> Path:
    if precision == "fp32":
        return fp32
    work = fp32.parent / precision
    shutil.copytree(fp32, work)
    (work / "manifest.json").unlink()
    samples = [{k: s[k] for k in ("camera", "lidar", "status")} for s in calib]
    options = ExportOptions(
        precision=precision,
        quantization=QuantizationConfig(calibration_samples=len(samples)),
    )
    spec = reduce_perception_precision(
        work,
        model.config,
        options,
        samples=samples,
        source=f"synthetic scenes (split calib, seed {CALIB_SEED})",
    )
    write_manifest(
        work,
        model.config,
        name=f"artemis-{model.config.name}-{precision}",
        version="bench",
        command_to_expert=dict(
            zip(("left", "straight", "right", "unknown"), model.config.planner.command_experts)
        ),
        precision=spec,
        provenance=Provenance(data="bench"),
    )
    return work


def timed(fn: Any) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def latency(runtimes: dict[str, PlannerRuntime], sample: dict, rounds: int) -> dict[str, dict]:
    inputs = {k: sample[k] for k in ("camera", "lidar", "status")}
    perception: dict[str, list[float]] = {v: [] for v in runtimes}
    plan: dict[str, list[float]] = {v: [] for v in runtimes}
    for runtime in runtimes.values():
        runtime.warmup(2)
    for r in range(rounds):
        order = list(runtimes)[r % len(runtimes) :] + list(runtimes)[: r % len(runtimes)]
        for name in order:
            runtime = runtimes[name]
            session = runtime.sessions["perception"]
            perception[name].append(timed(lambda s=session: s.run(None, inputs)))
            plan[name].append(timed(lambda rt=runtime: rt.plan(**inputs)))
    out = {}
    for name in runtimes:
        p, q = sorted(perception[name]), sorted(plan[name])
        out[name] = {
            "perception_ms_median": statistics.median(p),
            "perception_ms_p90": p[int(0.9 * (len(p) - 1))],
            "plan_ms_median": statistics.median(q),
            "plan_ms_p90": q[int(0.9 * (len(q) - 1))],
        }
    base = out["fp32"]
    for name in runtimes:
        out[name]["perception_speedup_vs_fp32"] = (
            base["perception_ms_median"] / out[name]["perception_ms_median"]
        )
        out[name]["plan_speedup_vs_fp32"] = base["plan_ms_median"] / out[name]["plan_ms_median"]
    return out


def accuracy(runtimes: dict[str, PlannerRuntime], model: ArtemisModel, test: list[dict]) -> dict:
    stats: dict[str, dict[str, list[float]]] = {
        v: {"disp": [], "gt": [], "topk": []} for v in runtimes
    }
    for sample in test:
        inputs = (sample["camera"], sample["lidar"], sample["status"])
        reference = torch_reference(model, *inputs)
        for name, runtime in runtimes.items():
            result = runtime.plan(*inputs)
            disp = np.linalg.norm(
                result.trajectory[0, :, :2] - reference["trajectory"][0, :, :2], axis=-1
            )
            gt = np.linalg.norm(result.trajectory[0, :, :2] - sample["target"][:, :2], axis=-1)
            stats[name]["disp"] += disp.tolist()
            stats[name]["gt"].append(float(gt.mean()))
            agree = result.topk_indices == reference["topk_indices"]
            stats[name]["topk"].append(float(agree.mean()))
    torch_gt = [
        float(
            np.linalg.norm(
                torch_reference(model, s["camera"], s["lidar"], s["status"])["trajectory"][0, :, :2]
                - s["target"][:, :2],
                axis=-1,
            ).mean()
        )
        for s in test
    ]
    out = {"torch_fp32_ade_vs_logged_m": float(np.mean(torch_gt))}
    for name, s in stats.items():
        out[name] = {
            "mean_displacement_vs_torch_fp32_m": float(np.mean(s["disp"])),
            "max_displacement_vs_torch_fp32_m": float(np.max(s["disp"])),
            "ade_vs_logged_m": float(np.mean(s["gt"])),
            "topk_agreement_vs_torch": float(np.mean(s["topk"])),
        }
    for name in stats:
        out[name]["ade_change_vs_fp32_m"] = (
            out[name]["ade_vs_logged_m"] - out["fp32"]["ade_vs_logged_m"]
        )
    return out


def bench_config(
    model: ArtemisModel, work: Path, calib: SceneLoader, test: SceneLoader, args: argparse.Namespace
) -> dict:
    config = model.config
    calib_items = scene_features(calib, config, args.calibration_scenes)
    test_items = scene_features(test, config, args.test_scenes)
    start = time.perf_counter()
    exported = export_bundle(model, work / "fp32", ExportOptions(parity_batch=1))
    export_s = time.perf_counter() - start
    bundles = {v: make_variant(work / "fp32", v, model, calib_items) for v in VARIANTS}
    runtimes = {v: PlannerRuntime(b, intra_op_threads=args.threads) for v, b in bundles.items()}
    result = {
        "export_s": export_s,
        "fp32_export_parity": exported.parity.as_dict(),
        "calibration_scenes": len(calib_items),
        "test_scenes": len(test_items),
        "perception_file_mb": {
            v: (b / "perception.onnx").stat().st_size / 1e6 for v, b in bundles.items()
        },
        "precision_method": {
            v: runtimes[v].manifest.precision.method for v in VARIANTS if v != "fp32"
        },
        "latency": latency(runtimes, test_items[0], args.rounds),
        "trajectory": accuracy(runtimes, model, test_items),
    }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["demo", "paper"], choices=sorted(PRESETS))
    parser.add_argument("--checkpoint", type=Path, help="trained checkpoint (replaces --configs)")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--calibration-scenes", type=int, default=8)
    parser.add_argument("--test-scenes", type=int, default=8)
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results: dict[str, Any] = {
        "benchmark": "perception precision (fp32 / int8 QDQ / bf16 weights), onnxruntime CPU",
        "machine": machine(
            torch=torch.__version__, onnxruntime=ort.__version__, threads=args.threads
        ),
        "weights": (
            "checkpoint " + args.checkpoint.name
            if args.checkpoint
            else "random (seed 0), BatchNorm statistics calibrated on random inputs"
        ),
        "configs": {},
    }
    with tempfile.TemporaryDirectory(prefix="artemis-bench-quant-") as tmp:
        root = Path(tmp)
        frames = max(args.calibration_scenes, args.test_scenes) + 12
        calib = synthetic_scenes(root / "world", "calib", CALIB_SEED, frames)
        test = synthetic_scenes(root / "world", "test", TEST_SEED, frames)
        if args.checkpoint:
            models = [model_from_checkpoint(read_checkpoint(args.checkpoint), args.checkpoint)]
        else:
            models = []
            for name in args.configs:
                torch.manual_seed(MODEL_SEED)
                models.append(calibrate_batchnorm(ArtemisModel(PRESETS[name]()).eval()))
        for model in models:
            name = model.config.name
            print(f"== {name}", flush=True)
            results["configs"][name] = bench_config(model, root / name, calib, test, args)
            print(json.dumps(results["configs"][name]["latency"], indent=1), flush=True)
    emit(results, args.out, headline="configs")


if __name__ == "__main__":
    main()
