"""Training speed levers on this CPU: bf16 autocast (AMX), channels-last, threads, data loading.

One end-to-end training step (forward, the ARTEMIS loss, backward, AdamW) of ``--config`` at
``--batch`` on the same batches, side by side in one run. Each variant starts from the same
initial weights and dropout seed and trains ``--steps`` steps after ``--warmup``; the figures
are the median seconds per step and the loss curve against fp32 (does the lever hurt it?).
fp32 runs first and again last, so the machine's drift during the run shows. Data loading is timed
separately: a batch read from a feature cache on disk (the real format), against the step.
Writes bench/results/training.json.

    .venv/bin/python bench/bench_training.py --config demo --batch 16
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from results_io import emit, machine

from artemis.model.checkpoint import build_model
from artemis.model.config import ArtemisConfig, resolve_config
from artemis.model.data.dataset import CachedDataset, collate_batch
from artemis.model.data.random_cache import write_random_cache
from artemis.model.losses import ArtemisLoss

VARIANTS: dict[str, dict[str, Any]] = {
    "fp32": {},
    "bf16 autocast": {"bf16": True},
    "channels-last": {"channels_last": True},
    "bf16 autocast + channels-last": {"bf16": True, "channels_last": True},
    "fp32, 1 thread": {"threads": 1},
    "bf16 autocast, 1 thread": {"bf16": True, "threads": 1},
    "channels-last, 1 thread": {"channels_last": True, "threads": 1},
    "fp32 (again, last: the drift of the machine)": {},
}


def _batches(cfg: ArtemisConfig, root: Path, batch: int, count: int) -> list[dict]:
    write_random_cache(root, "bench", cfg.features, batch * count, seed=0)
    data = CachedDataset(root, "bench", cfg.features)
    return [collate_batch([data[i * batch + j] for j in range(batch)]) for i in range(count)]


def _to_channels_last(batch: dict) -> dict:
    features = {
        k: v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v
        for k, v in batch["features"].items()
    }
    return {**batch, "features": features}


def run_variant(
    model0: torch.nn.Module,
    cfg: ArtemisConfig,
    batches: list[dict],
    steps: int,
    warmup: int,
    bf16: bool = False,
    channels_last: bool = False,
    threads: int | None = None,
) -> dict[str, Any]:
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    model = copy.deepcopy(model0).train()
    torch.manual_seed(1)  # the same dropout draws in every variant
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
        batches = [_to_channels_last(b) for b in batches]
    loss_fn = ArtemisLoss(cfg.loss, stage="end_to_end")
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4, weight_decay=1e-4)
    autocast: Callable[[], Any] = (
        (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if bf16 else nullcontext
    )
    losses, times = [], []
    try:
        for step in range(warmup + steps):
            batch = batches[step % len(batches)]
            t0 = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            with autocast():
                preds = model(**batch["features"])
                total, _ = loss_fn(preds, batch["targets"])
            total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            if step >= warmup:
                times.append(time.perf_counter() - t0)
                losses.append(float(total.detach()))
    finally:
        torch.set_num_threads(previous)
    return {
        "s_per_step": float(np.median(times)),
        "s_per_step_mean": float(np.mean(times)),
        "losses": losses,
    }


def data_loading(cfg: ArtemisConfig, root: Path, batch: int) -> dict[str, float]:
    data = CachedDataset(root, "bench", cfg.features)
    times = []
    for i in range(len(data) // batch):
        t0 = time.perf_counter()
        collate_batch([data[i * batch + j] for j in range(batch)])
        times.append(time.perf_counter() - t0)
    return {"s_per_batch": float(np.median(times)), "batches": len(times)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="demo", help="model config preset or JSON file")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "training.json")
    args = p.parse_args()
    cfg = resolve_config(args.config)
    torch.manual_seed(0)
    model0 = build_model(cfg)
    result: dict[str, Any] = {
        "what": "one end-to-end training step per variant, same batches and initial weights",
        "command": f"python bench/bench_training.py --config {args.config} --batch {args.batch} "
        f"--steps {args.steps}",
        "config": args.config,
        "batch": args.batch,
        "torch": torch.__version__,
        "default_threads": torch.get_num_threads(),
        "machine": machine(),
        "variants": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        batches = _batches(cfg, Path(tmp), args.batch, 4)
        result["data_loading"] = data_loading(cfg, Path(tmp), args.batch)
        for name, options in VARIANTS.items():
            result["variants"][name] = run_variant(
                model0, cfg, batches, args.steps, args.warmup, **options
            )
            print(f"{name}: {result['variants'][name]['s_per_step']:.3f} s/step", file=sys.stderr)
    base = result["variants"]["fp32"]
    for name, entry in result["variants"].items():
        # Against fp32 at the same thread count: other reduction orders alone move the curve.
        same = result["variants"]["fp32, 1 thread" if "1 thread" in name else "fp32"]
        entry["speedup_vs_fp32"] = same["s_per_step"] / entry["s_per_step"]
        gap = np.abs(np.array(entry["losses"]) - np.array(same["losses"]))
        entry["loss_gap_vs_fp32"] = {
            "mean_abs": float(gap.mean()),
            "final_rel": float(gap[-1] / abs(same["losses"][-1])),
        }
    result["data_loading"]["share_of_fp32_step"] = (
        result["data_loading"]["s_per_batch"] / base["s_per_step"]
    )
    emit(result, args.out)


if __name__ == "__main__":
    main()
