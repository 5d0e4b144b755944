"""Execution provider × precision per graph of a bundle: latency and output error, side by side.

For every graph group (perception, the decoder graphs, refinement) and every candidate —
onnxruntime's CPU provider in fp32, OpenVINO in fp32 and OpenVINO with the bf16 inference
precision hint (AMX) — this times the graph on the inputs a real plan feeds it (batch 1; the
decoder graphs at step 4, also with the 6 rows of a plan with proposals) and reports the
largest output difference against CPU fp32, relative to that output's range. Then it plans
the same inputs end to end with each whole-bundle execution plan and reports the waypoint
differences and top-k agreement against CPU fp32. Candidates are interleaved round by round.

It needs ``onnxruntime-openvino`` (the ``serve-openvino`` extra) for the OpenVINO rows; with
plain onnxruntime only the CPU rows run. Usage:
``python bench/bench_providers.py --bundle DIR [--rounds 20] [--threads 2] [--out FILE]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from results_io import emit, machine

from artemis.core.manifest import ExecutionPlan, ExecutionSpec, graph_group
from artemis.service.execution import Resolved, cpu_flags, openvino_installed, session_providers
from artemis.service.runtime import PlannerRuntime, session_options

CANDIDATES = (("cpu", "fp32"), ("openvino", "fp32"), ("openvino", "bf16"))
STEP = 4


def graph_inputs(runtime: PlannerRuntime, seed: int = 0) -> dict[str, list[dict[str, np.ndarray]]]:
    """Per graph, the feeds of a real plan (batch 1, and the decoder at 6 rows too)."""
    rng = np.random.default_rng(seed)
    camera = rng.random((1, *runtime.camera_shape), dtype=np.float32)
    lidar = (rng.random((1, *runtime.lidar_shape)) < 0.05).astype(np.float32)
    status = np.zeros((1, 8), dtype=np.float32)
    status[0, 1], status[0, 4] = 1.0, 8.0
    perception = runtime.perceive(camera, lidar, status)
    keys, values = runtime.bev_key_values(perception["bev_tokens"])
    filled = perception["plan_queries"][:, : STEP + 1].copy()
    encoder = runtime.sessions["step_encoder"]
    step = np.array(STEP, dtype=np.int64)
    context, _ = encoder.run(
        None, {"filled_queries": filled, "ego_query": perception["ego_query"], "step": step}
    )
    feeds: dict[str, list[dict[str, np.ndarray]]] = {
        "perception": [{"camera": camera, "lidar": lidar, "status": status}],
        "bev_kv": [{"bev_tokens": perception["bev_tokens"]}],
        "step_encoder": [
            {
                "filled_queries": np.repeat(filled, rows, 0),
                "ego_query": np.repeat(perception["ego_query"], rows, 0),
                "step": step,
            }
            for rows in (1, 6)
        ],
        "step_head": [
            {"query": np.repeat(context[:, -1], rows, 0), "noise": np.zeros((rows, 3), np.float32)}
            for rows in (1, 6)
        ],
        "expert_0": [
            {
                "context": np.repeat(context, rows, 0),
                "bev_keys": np.repeat(keys[:, 0], rows, 0),
                "bev_values": np.repeat(values[:, 0], rows, 0),
            }
            for rows in (1, 6)
        ],
        "refinement": [
            {
                "trajectory": rng.normal(0, 5, (1, runtime.num_steps, 3)).astype(np.float32),
                "semantic_features": perception["semantic_features"],
                "agent_queries": perception["agent_queries"],
                "ego_query": perception["ego_query"],
            }
        ],
    }
    return feeds


def _session(
    runtime: PlannerRuntime, graph: str, resolved: Resolved, threads: int
) -> ort.InferenceSession:
    spec = dict(runtime.manifest.graphs.items())[graph]
    return ort.InferenceSession(
        str(runtime.bundle_dir / spec.file),
        session_options(threads, 1),
        providers=session_providers(resolved, threads),
    )


def _relative_error(got: list[np.ndarray], want: list[np.ndarray]) -> float:
    worst = 0.0
    for g, w in zip(got, want, strict=True):
        span = float(np.ptp(w)) or 1.0
        worst = max(worst, float(np.abs(g.astype(np.float64) - w).max()) / span)
    return worst


def bench_graphs(
    runtime: PlannerRuntime, candidates, rounds: int, threads: int
) -> list[dict[str, Any]]:
    feeds = graph_inputs(runtime)
    rows = []
    for graph, cases in feeds.items():
        sessions = {}
        for provider, precision in candidates:
            try:
                sessions[(provider, precision)] = _session(
                    runtime, graph, Resolved(provider, precision), threads
                )
            except Exception as exc:  # an OpenVINO compile failure is a result, not a crash
                rows.append(
                    {
                        "graph": graph,
                        "provider": provider,
                        "precision": precision,
                        "error": str(exc)[:300],
                    }
                )
        for feed in cases:
            reference = sessions[("cpu", "fp32")].run(None, feed)
            times: dict[tuple[str, str], list[float]] = {key: [] for key in sessions}
            outputs = {key: s.run(None, feed) for key, s in sessions.items()}  # warm-up
            for _ in range(rounds):
                for key, session in sessions.items():
                    start = time.perf_counter()
                    session.run(None, feed)
                    times[key].append((time.perf_counter() - start) * 1e3)
            batch = next(iter(feed.values())).shape[0]
            for (provider, precision), samples in times.items():
                rows.append(
                    {
                        "graph": graph,
                        "group": graph_group(graph),
                        "rows": batch,
                        "provider": provider,
                        "precision": precision,
                        "median_ms": round(statistics.median(samples), 3),
                        "min_ms": round(min(samples), 3),
                        "max_rel_error": _relative_error(outputs[(provider, precision)], reference),
                        "session_providers": sessions[(provider, precision)].get_providers(),
                    }
                )
    return rows


def bench_plans(
    bundle: Path, plans: dict[str, ExecutionPlan], rounds: int, threads: int
) -> dict[str, Any]:
    """Whole plans with each execution plan: latency per stage and change against cpu fp32."""
    runtimes = {}
    for name, plan in plans.items():
        runtimes[name] = PlannerRuntime(bundle, intra_op_threads=threads, plan=plan)
    rng = np.random.default_rng(1)
    first = next(iter(runtimes.values()))
    cases = []
    for _ in range(4):
        camera = rng.random((1, *first.camera_shape), dtype=np.float32)
        lidar = (rng.random((1, *first.lidar_shape)) < 0.05).astype(np.float32)
        status = np.zeros((1, 8), dtype=np.float32)
        status[0, rng.integers(0, 4)] = 1.0
        status[0, 4] = rng.uniform(2, 14)
        cases.append((camera, lidar, status))
    results: dict[str, Any] = {}
    reference = {i: first.plan(*c, proposals=True) for i, c in enumerate(cases)}
    timings: dict[str, list[dict[str, float]]] = {name: [] for name in runtimes}
    for runtime in runtimes.values():
        runtime.warmup()
    for _ in range(rounds):
        for name, runtime in runtimes.items():
            for proposals in (False, True):
                out = runtime.plan(*cases[0], proposals=proposals)
                timings[name].append({"proposals": proposals, **out.timings_ms})
    for name, runtime in runtimes.items():
        diffs, routed, agree = [], [], []
        for i, case in enumerate(cases):
            out = runtime.plan(*case, proposals=True)
            ref = reference[i]
            diffs.append(np.linalg.norm(out.trajectory[..., :2] - ref.trajectory[..., :2], axis=-1))
            routed.append(np.linalg.norm(out.proposals[..., :2] - ref.proposals[..., :2], axis=-1))
            agree.append(
                float(
                    (np.sort(out.topk_indices, -1) == np.sort(ref.topk_indices, -1)).all(-1).mean()
                )
            )
        stages = {}
        for proposals in (False, True):
            picked = [t for t in timings[name] if t["proposals"] == proposals]
            stages["proposals" if proposals else "routed"] = {
                k: round(statistics.median(t[k] for t in picked), 2)
                for k in picked[0]
                if k != "proposals"
            }
        results[name] = {
            "execution": plans[name].model_dump(),
            "median_ms": stages,
            "waypoint_shift_m": {"mean": float(np.mean(diffs)), "max": float(np.max(diffs))},
            "proposal_shift_m": {"mean": float(np.mean(routed)), "max": float(np.max(routed))},
            "topk_agreement": float(np.mean(agree)),
        }
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    machine_start = machine()
    candidates = CANDIDATES if openvino_installed() else CANDIDATES[:1]
    runtime = PlannerRuntime(args.bundle, intra_op_threads=args.threads, provider="cpu")
    graphs = bench_graphs(runtime, candidates, args.rounds, args.threads)
    plans = {"cpu_fp32": ExecutionPlan()}
    if openvino_installed():
        ov_bf16 = ExecutionSpec(provider="openvino", precision="bf16")
        plans["perception_openvino_bf16"] = ExecutionPlan(perception=ov_bf16)
        plans["all_openvino_bf16"] = ExecutionPlan(
            perception=ov_bf16, decoder=ov_bf16, refinement=ov_bf16
        )
        plans["perception_bf16_decoder_ov_fp32"] = ExecutionPlan(
            perception=ov_bf16, decoder=ExecutionSpec(provider="openvino", precision="fp32")
        )
    result = {
        "benchmark": "execution provider × precision per graph, and whole plans",
        "bundle": runtime.manifest.name,
        "machine": {
            **machine_start,
            "bf16_flags": sorted(f for f in cpu_flags() if "bf16" in f or "amx" in f),
            "onnxruntime": ort.__version__,
        },
        "threads": args.threads,
        "rounds": args.rounds,
        "graphs": graphs,
        "plans": bench_plans(args.bundle, plans, args.rounds, args.threads),
    }
    emit(result, args.out)


if __name__ == "__main__":
    main()
