"""Training throughput of the three MoE dispatch modes, side by side in one run.

For each batch size and dispatch (batch-reallocation, dense, per-sample) it times optimizer
steps of the ``demo`` config on random inputs of the right shapes (so data loading is not
measured), in two ways:

* ``full``: the end-to-end stage's complete step (perception, planner, refinement, the
  staged loss, backward, AdamW);
* ``planner``: the autoregressive MoE planner alone (forward over the 8 steps, an L1 + NLL
  loss, backward, AdamW) on fixed BEV tokens, where the dispatch is the only difference.

Modes are interleaved round by round, and every model starts from the same seed, so all
modes see the same weights, routing and machine load. The paper reports 7-26x for batch
reallocation over the naive per-sample loop on an A100.

Usage: ``python bench/bench_dispatch.py [--batches 16 32 64] [--rounds 3] [--out FILE]``
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from results_io import emit, machine

from artemis.model.checkpoint import build_model
from artemis.model.config import ArtemisConfig, demo_config
from artemis.model.data.dataset import collate_batch
from artemis.model.data.random_cache import random_entry
from artemis.model.losses import ArtemisLoss, gaussian_nll, trajectory_l1
from artemis.model.moe import DISPATCH_MODES, learned_route_mask

RESULT = Path(__file__).resolve().parent / "results" / "dispatch.json"


def make_batch(config: ArtemisConfig, size: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(size):
        entry = random_entry(config.features, rng, command=int(rng.integers(0, 4)))
        sample = {k: torch.from_numpy(v) for k, v in entry.items()}
        sample["token"] = f"b{i}"
        samples.append(sample)
    return collate_batch(samples)


def build(
    config: ArtemisConfig, mode: str, seed: int
) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    config = config.replace(planner=dataclasses.replace(config.planner, dispatch=mode))
    torch.manual_seed(seed)
    model = build_model(config).train()
    return model, torch.optim.AdamW(model.parameters(), lr=2e-4, weight_decay=1e-4)


def _full(model, optimizer, *, loss_fn, batch) -> None:
    optimizer.zero_grad(set_to_none=True)
    total, _ = loss_fn(model(**batch["features"]), batch["targets"])
    total.backward()
    optimizer.step()


def _planner(model, optimizer, *, inputs, target) -> None:
    optimizer.zero_grad(set_to_none=True)
    bev, status = inputs
    planner = model.planner
    mask = learned_route_mask(bev.shape[0], planner.num_experts, bev.device)
    plan = planner(bev, planner.encode_ego(status), mask, None)
    loss = 15.0 * trajectory_l1(plan.mu, target) + 0.2 * gaussian_nll(plan.mu, plan.sigma, target)
    loss.backward()
    optimizer.step()


def run(batches: list[int], rounds: int, steps: int, seed: int) -> dict:
    config = demo_config()
    loss_fn = ArtemisLoss(config.loss, stage="end_to_end")
    rows = []
    for size in batches:
        batch = make_batch(config, size, seed)
        models = {mode: build(config, mode, seed) for mode in DISPATCH_MODES}
        with torch.no_grad():
            perception = models[DISPATCH_MODES[0]][0].perception(
                batch["features"]["camera"], batch["features"]["lidar"]
            )
        planner_inputs = (perception.bev_tokens.detach(), batch["features"]["status"])
        target = batch["targets"]["trajectory"]
        kinds = {
            "full": functools.partial(_full, loss_fn=loss_fn, batch=batch),
            "planner": functools.partial(_planner, inputs=planner_inputs, target=target),
        }
        times: dict[tuple[str, str], list[float]] = {}
        for kind, fn in kinds.items():
            for model, opt in models.values():
                fn(model, opt)  # warm-up
            for _ in range(rounds):
                for mode, (model, opt) in models.items():
                    tic = time.perf_counter()
                    for _ in range(steps):
                        fn(model, opt)
                    times.setdefault((kind, mode), []).append((time.perf_counter() - tic) / steps)
        for (kind, mode), values in times.items():
            median = statistics.median(values)
            rows.append(
                {
                    "batch": size,
                    "kind": kind,
                    "dispatch": mode,
                    "step_s": median,
                    "samples_per_s": size / median,
                }
            )
            print(f"batch {size:3d} {kind:8s} {mode:19s} {size / median:8.1f} samples/s")
    return {"rows": rows, "speedup": speedups(rows)}


def speedups(rows: list[dict]) -> dict[str, dict[str, float]]:
    """batch-reallocation (and dense) throughput over per-sample, per kind and batch."""
    out: dict[str, dict[str, float]] = {}
    index = {(r["kind"], r["batch"], r["dispatch"]): r["samples_per_s"] for r in rows}
    for kind, size, mode in index:
        if mode == "per-sample":
            continue
        base = index[(kind, size, "per-sample")]
        out.setdefault(f"{mode}/per-sample {kind}", {})[str(size)] = (
            index[(kind, size, mode)] / base
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="+", default=[16, 32, 64])
    p.add_argument("--rounds", type=int, default=3, help="timed rounds per mode (median)")
    p.add_argument("--steps", type=int, default=1, help="optimizer steps per timed round")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=RESULT)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    machine_start = machine()
    result = run(args.batches, args.rounds, args.steps, args.seed)
    result["machine"] = machine_start
    result["setup"] = {
        "config": "demo",
        "device": "cpu",
        "threads": args.threads,
        "torch": torch.__version__,
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "note": "median step time; modes interleaved; same seed, weights and routing per mode",
    }
    emit(result, args.out, headline="speedup")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
