"""Reduced-precision variants of the perception graph and of the expert graphs.

* ``int8``: onnxruntime static quantization in QDQ format (S8S8, the CPU default the
  onnxruntime docs recommend; VNNI/AMX run it), per-channel weights, calibrated on feature
  tensors: a feature cache split (synthetic scenes through ``artemis cache``) or, when none is
  given, random feature tensors. Only ``op_types`` are quantized (default: Conv, the ResNet
  branches); attention, the heads and the ego MLP stay fp32 as the onnxruntime docs advise
  for transformers and regression heads.
* ``bf16``: the graph's float weights stored as bfloat16 (round-to-nearest-even) and cast
  back to fp32 inside the graph. onnxruntime's CPU execution provider has no bf16 kernels
  (Conv / MatMul / Add in bf16 fail to load), so compute stays fp32: the file halves, the
  numerics are those of bf16 weights, the latency is fp32's. Real bf16 compute needs the
  OpenVINO execution provider (``artemis serve --provider openvino``, the
  ``serve-openvino`` extra), which runs the fp32 graph with its bf16 inference precision.
* decoder ``int8``: dynamic quantization of the expert graphs' MatMul weights
  (:func:`quantize_decoder_int8`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quant_pre_process,
    quantize_dynamic,
    quantize_static,
)

from artemis.core.config import STATUS_DIM, FeatureConfig
from artemis.core.manifest import PERCEPTION_INPUTS

CalibrationName = Literal["minmax", "entropy", "percentile"]
CALIBRATION_METHODS = {
    "minmax": CalibrationMethod.MinMax,
    "entropy": CalibrationMethod.Entropy,
    "percentile": CalibrationMethod.Percentile,
}
Features = dict[str, np.ndarray]


@dataclass(frozen=True)
class QuantizationConfig:
    """Knobs of both variants. ``bf16_min_elements``: smaller tensors (biases, norms, shape
    constants) stay fp32, they cost nothing and some are integer-like."""

    calibration_samples: int = 32
    op_types: tuple[str, ...] = ("Conv",)
    per_channel: bool = True
    calibrate_method: CalibrationName = "minmax"
    preprocess: bool = True
    bf16_min_elements: int = 16

    def __post_init__(self) -> None:
        if self.calibration_samples < 1:
            raise ValueError(f"calibration_samples must be >= 1, got {self.calibration_samples}")
        if self.calibrate_method not in CALIBRATION_METHODS:
            raise ValueError(
                f"calibrate_method {self.calibrate_method!r}; expected one of "
                f"{sorted(CALIBRATION_METHODS)}"
            )
        if not self.op_types:
            raise ValueError("op_types must name at least one ONNX op to quantize")

    def describe_int8(self) -> str:
        return (
            f"int8 QDQ static (S8S8), {'per-channel' if self.per_channel else 'per-tensor'} "
            f"weights, ops {list(self.op_types)}, {self.calibrate_method} calibration"
        )

    def describe_bf16(self) -> str:
        return (
            "bf16 weights (round-to-nearest-even, tensors >= "
            f"{self.bf16_min_elements} elements), fp32 compute on the CPU execution provider"
        )


class FeatureReader(CalibrationDataReader):
    """Feeds perception one sample (batch 1) at a time."""

    def __init__(self, samples: Sequence[Features]) -> None:
        if not samples:
            raise ValueError("calibration needs at least one sample")
        self.samples = list(samples)
        self._iter: Iterator[Features] = iter(self.samples)

    def get_next(self) -> Features | None:
        return next(self._iter, None)

    def rewind(self) -> None:
        self._iter = iter(self.samples)


def random_calibration(
    config: FeatureConfig, num: int, seed: int = 0, lidar_channels: int | None = None
) -> list[Features]:
    """Random feature tensors in the features' value ranges ([0, 1] images and histograms,
    a one-hot command, velocity and acceleration of a few m/s)."""
    rng = np.random.default_rng(seed)
    channels = config.lidar.channels if lidar_channels is None else lidar_channels
    samples = []
    for _ in range(num):
        status = np.zeros((1, STATUS_DIM), np.float32)
        status[0, rng.integers(0, 4)] = 1.0
        status[0, 4:] = rng.normal(0.0, 2.0, 4)
        samples.append(
            {
                "camera": rng.random((1, 3, config.camera.height, config.camera.width), np.float32),
                "lidar": rng.random(
                    (1, channels, config.lidar.height, config.lidar.width), np.float32
                ),
                "status": status,
            }
        )
    return samples


def cache_calibration(
    cache_root: str | Path, split: str, config: FeatureConfig, num: int
) -> list[Features]:
    """Up to ``num`` samples of a feature-cache split, evenly spaced over its tokens."""
    from artemis.model.data.dataset import CachedDataset

    dataset = CachedDataset(cache_root, split, config)
    indices = np.unique(np.linspace(0, len(dataset) - 1, min(num, len(dataset))).astype(int))
    samples = []
    for index in indices:
        item = dataset[int(index)]
        samples.append({k: item[k].numpy()[None].astype(np.float32) for k in PERCEPTION_INPUTS})
    return samples


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    logger = logging.getLogger()
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        logger.setLevel(level)


def quantize_int8(
    source: Path, target: Path, samples: Sequence[Features], config: QuantizationConfig
) -> None:
    """Static QDQ int8 quantization of ``source`` into ``target``, checked by onnx.checker."""
    with tempfile.TemporaryDirectory(prefix="artemis-quant-") as tmp:
        model_path = source
        if config.preprocess:
            model_path = Path(tmp) / "preprocessed.onnx"
            with _quiet():
                quant_pre_process(str(source), str(model_path), skip_symbolic_shape=True)
        with _quiet():
            quantize_static(
                str(model_path),
                str(target),
                FeatureReader(samples),
                quant_format=QuantFormat.QDQ,
                op_types_to_quantize=list(config.op_types),
                per_channel=config.per_channel,
                activation_type=QuantType.QInt8,
                weight_type=QuantType.QInt8,
                calibrate_method=CALIBRATION_METHODS[config.calibrate_method],
                extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
            )
    onnx.checker.check_model(str(target), full_check=True)


DECODER_INT8_WEIGHT_BITS = 7  # reduce_range: see quantize_decoder_int8
DECODER_INT8_METHOD = (
    "onnxruntime dynamic quantization of every expert graph's MatMul weights (int8 with a "
    "7-bit range, per-channel; activations quantized per call), the other graphs fp32"
)
TRAJECTORY_INT8_METHOD = (
    "onnxruntime dynamic quantization of the trajectory graph's MatMul weights (int8 with a "
    "7-bit range, per-channel; activations quantized per call), perception fp32"
)


def quantize_decoder_int8(source: Path, target: Path) -> None:
    """Dynamic int8 quantization of one expert graph: its weights become int8 (4× fewer
    bytes read per call, the decoder's bound at batch 1) and onnxruntime's integer MatMul
    kernels (VNNI / AMX-INT8) run it, with activations quantized on the fly.

    The weights use 7 of the 8 bits (``reduce_range``), as onnxruntime recommends for CPUs
    without VNNI: there its u8×s8 kernel (``vpmaddubsw``) adds pairs of products in int16,
    which saturates with full-range weights (255·127·2 > 32767). A bundle should plan alike on
    every x86 CPU it may be served on, so the bit is given up everywhere: on an AVX2-only CPU
    (AMD EPYC) one demo expert's output moved 6.4 % of its range with full-range weights
    and 0.47 % with 7-bit ones, at the same speed."""
    with _quiet():
        quantize_dynamic(
            str(source),
            str(target),
            op_types_to_quantize=["MatMul"],
            per_channel=True,
            reduce_range=DECODER_INT8_WEIGHT_BITS == 7,  # 7-bit weights
            weight_type=QuantType.QInt8,
        )
    onnx.checker.check_model(str(target), full_check=True)


def _to_bf16_bits(values: np.ndarray) -> np.ndarray:
    """float32 → bfloat16 bit patterns, round to nearest even (NaN kept quiet)."""
    bits = np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)
    rounding = ((bits >> 16) & 1) + np.uint32(0x7FFF)
    rounded = ((bits + rounding) >> 16).astype(np.uint16)
    nan = np.isnan(values)
    rounded[nan] = np.uint16(0x7FC0)
    return rounded


def bf16_round(values: np.ndarray) -> np.ndarray:
    """The float32 values a bf16 store gives back (for tests and error estimates)."""
    return (_to_bf16_bits(values).astype(np.uint32) << 16).view(np.float32)


def convert_bf16_weights(source: Path, target: Path, config: QuantizationConfig) -> int:
    """Store float32 initializers as bf16 + an in-graph Cast to fp32; returns how many."""
    model = onnx.load(str(source))
    graph = model.graph
    kept, casts, converted = [], [], 0
    for init in graph.initializer:
        size = int(np.prod(init.dims)) if init.dims else 1
        if init.data_type != TensorProto.FLOAT or size < config.bf16_min_elements:
            kept.append(init)
            continue
        values = numpy_helper.to_array(init)
        stored = f"{init.name}__bf16"
        kept.append(
            helper.make_tensor(
                stored, TensorProto.BFLOAT16, init.dims, _to_bf16_bits(values).tobytes(), raw=True
            )
        )
        casts.append(helper.make_node("Cast", [stored], [init.name], to=TensorProto.FLOAT))
        converted += 1
    del graph.initializer[:]
    graph.initializer.extend(kept)
    nodes = list(graph.node)
    del graph.node[:]
    graph.node.extend(casts + nodes)
    onnx.save(model, str(target))
    onnx.checker.check_model(str(target), full_check=True)
    return converted
