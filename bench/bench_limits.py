"""How close serving comes to this CPU's limits: matmul peaks and memory bandwidth.

Measures, on this machine:

* the matmul peak: fp32 and bf16 (AMX through oneDNN) with torch, and int8 with
  onnxruntime's ``MatMulInteger`` (VNNI / AMX-INT8 in MLAS), 2048×2048 squares, all threads;
* the memory bandwidth: a streaming read (sum) and a copy of a 1 GiB float32 array;
* the paper perception's FLOPs (``torch.utils.flop_counter`` on one sample), and with
  ``--providers`` (the JSON of ``bench_providers.py``) the achieved TFLOP/s of each provider;
* the bytes of weights the decoder reads per step at batch 1 (step encoder, the shared
  expert, the top-k private experts, head) against the bandwidth, with the step time from
  ``--providers``.

Usage: ``python bench/bench_limits.py [--bundle runs/bench/paper] [--providers FILE] [--out FILE]``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import TensorProto, helper, numpy_helper
from results_io import emit, machine

from artemis.core.manifest import load_bundle_manifest
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import paper_config

SIZE = 2048


def _best(fn, repeats: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def torch_peak(dtype: torch.dtype) -> float:
    a = torch.randn(SIZE, SIZE).to(dtype)
    b = torch.randn(SIZE, SIZE).to(dtype)
    seconds = _best(lambda: torch.matmul(a, b))
    return 2 * SIZE**3 / seconds / 1e12


def int8_peak() -> float:
    graph = helper.make_graph(
        [helper.make_node("MatMulInteger", ["a", "b"], ["c"])],
        "int8_matmul",
        [
            helper.make_tensor_value_info("a", TensorProto.INT8, [SIZE, SIZE]),
            helper.make_tensor_value_info("b", TensorProto.INT8, [SIZE, SIZE]),
        ],
        [helper.make_tensor_value_info("c", TensorProto.INT32, [SIZE, SIZE])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feeds = {k: rng.integers(-100, 100, (SIZE, SIZE), dtype=np.int8) for k in ("a", "b")}
    seconds = _best(lambda: session.run(None, feeds))
    return 2 * SIZE**3 / seconds / 1e12


def bandwidth() -> dict[str, float]:
    data = np.ones(1 << 28, dtype=np.float32)  # 1 GiB
    out = np.empty_like(data)
    read = _best(lambda: data.sum(), 3)
    copy = _best(lambda: np.copyto(out, data), 3)
    return {"read_gb_s": data.nbytes / read / 1e9, "copy_gb_s": 2 * data.nbytes / copy / 1e9}


def perception_gflop() -> float:
    from torch.utils.flop_counter import FlopCounterMode

    model = ArtemisModel(paper_config()).eval().requires_grad_(False)
    camera = torch.rand(1, *model.perception.camera_shape)
    lidar = torch.rand(1, *model.perception.lidar_shape)
    with FlopCounterMode(display=False) as counter:
        model.perception(camera, lidar)
    return counter.get_total_flops() / 1e9


def weight_bytes(path: Path) -> int:
    model = onnx.load(str(path))
    return sum(numpy_helper.to_array(init).nbytes for init in model.graph.initializer)


def decoder_bytes_per_step(bundle: Path) -> dict[str, Any]:
    manifest = load_bundle_manifest(bundle, verify=False)
    graphs = dict(manifest.graphs.items())
    per_graph = {name: weight_bytes(bundle / spec.file) for name, spec in graphs.items()}
    experts = manifest.experts
    step = (
        per_graph["step_encoder"]
        + per_graph["step_head"]
        + sum(per_graph[n] for n in experts.shared_names)
        + experts.top_k * per_graph[experts.names[0]]
    )
    return {
        "weights_mb_per_graph": {k: v / 1e6 for k, v in per_graph.items()},
        "step_mb": step / 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, help="a paper-config bundle (decoder weights)")
    parser.add_argument("--providers", type=Path, help="bench_providers.py JSON of that bundle")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    result: dict[str, Any] = {
        "benchmark": "CPU limits: matmul peaks, bandwidth",
        "machine": machine(),
    }
    result["threads"] = torch.get_num_threads()
    result["peak_tflops"] = {
        "fp32": torch_peak(torch.float32),
        "bf16": torch_peak(torch.bfloat16),
        "int8_tops": int8_peak(),
    }
    result["memory"] = bandwidth()
    result["perception_gflop"] = perception_gflop()
    if args.bundle:
        result["decoder"] = decoder_bytes_per_step(args.bundle)
    if args.providers:
        providers = json.loads(args.providers.read_text())
        achieved = {}
        for row in providers["graphs"]:
            if row.get("graph") == "perception" and "median_ms" in row:
                key = f"{row['provider']}_{row['precision']}"
                achieved[key] = result["perception_gflop"] / row["median_ms"]  # GFLOP/ms = TFLOP/s
        result["perception_achieved_tflops"] = achieved
        plans = providers["plans"]
        if args.bundle and "perception_openvino_bf16" in plans:
            decoder_ms = plans["perception_openvino_bf16"]["median_ms"]["routed"]["decoder"]
            step_ms = decoder_ms / 8
            step_mb = result["decoder"]["step_mb"]
            result["decoder"].update(
                step_ms=step_ms,
                weights_gb_s=step_mb / step_ms,  # MB/ms = GB/s
                share_of_read_bandwidth=step_mb / step_ms / result["memory"]["read_gb_s"],
            )
    emit(result, args.out)


if __name__ == "__main__":
    main()
