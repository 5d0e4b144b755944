"""Reduced-precision perception: int8 QDQ (calibrated) and bf16 weights, recorded in the manifest."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto

from artemis.core.manifest import PrecisionSpec, Provenance, load_bundle_manifest
from artemis.export.build import ExportOptions, reduce_perception_precision
from artemis.export.bundle import write_manifest
from artemis.export.parity import check_parity, random_inputs
from artemis.export.quantize import (
    QuantizationConfig,
    bf16_round,
    cache_calibration,
    random_calibration,
)
from artemis.model.data.random_cache import write_random_cache
from artemis.service.runtime import PlannerRuntime

CALIBRATION_SAMPLES = 4
# Random-weight demo model: int8 / bf16 perception moves waypoints by millimetres; a broken
# quantization (wrong scales, swapped inputs) moves them by metres.
REDUCED_TOLERANCE_M = 0.1
DRIVING = ("left", "straight", "right", "unknown")


def _variant(
    demo_bundle: Path, demo_model, tmp_path: Path, options: ExportOptions
) -> tuple[Path, PlannerRuntime]:
    work = tmp_path / options.precision
    shutil.copytree(demo_bundle, work)
    (work / "manifest.json").unlink()
    precision = reduce_perception_precision(work, demo_model.config, options)
    write_manifest(
        work,
        demo_model.config,
        name="artemis-demo",
        version="0",
        command_to_expert=dict(zip(("left", "straight", "right", "unknown"), range(4))),
        precision=precision,
        provenance=Provenance(),
    )
    return work, PlannerRuntime(work, intra_op_threads=1)


def _elements(tensor: onnx.TensorProto) -> int:
    return int(np.prod(tensor.dims))


def _conv_weights(model: onnx.ModelProto) -> int:
    return sum(1 for node in model.graph.node if node.op_type == "Conv")


def test_int8_random_calibration(demo_bundle: Path, demo_model, tmp_path: Path) -> None:
    options = ExportOptions(
        precision="int8",
        quantization=QuantizationConfig(calibration_samples=CALIBRATION_SAMPLES),
    )
    work, runtime = _variant(demo_bundle, demo_model, tmp_path, options)
    manifest = load_bundle_manifest(work)
    assert manifest.precision.perception == "int8"
    assert manifest.precision.decoder == manifest.precision.refinement == "fp32"
    assert "QDQ" in manifest.precision.method
    assert manifest.precision.calibration.startswith("random feature tensors")
    quantized = onnx.load(str(work / "perception.onnx"))
    ops = [node.op_type for node in quantized.graph.node]
    assert ops.count("QuantizeLinear") > 0 and ops.count("DequantizeLinear") > 0
    int8_weights = [i for i in quantized.graph.initializer if i.data_type == TensorProto.INT8]
    fp32_convs = _conv_weights(onnx.load(str(demo_bundle / "perception.onnx")))
    assert len(int8_weights) >= fp32_convs > 0
    report = check_parity(demo_model, runtime, random_inputs(demo_model, 2, seed=3), samples=1)
    assert 0 < report.waypoint_error < REDUCED_TOLERANCE_M, report.summary()


def test_int8_calibrated_on_a_feature_cache(
    demo_bundle: Path, demo_model, tmp_path: Path, synthetic_features
) -> None:
    cfg = demo_model.config.features
    cache = tmp_path / "cache"
    write_random_cache(cache, "calib", cfg, num=3, seed=1)
    samples = cache_calibration(cache, "calib", cfg, num=10)
    assert len(samples) == 3
    assert samples[0]["camera"].shape == (1, 3, cfg.camera.height, cfg.camera.width)
    options = ExportOptions(
        precision="int8",
        calibration_data=cache,
        calibration_split="calib",
        quantization=QuantizationConfig(calibration_samples=3),
    )
    work, runtime = _variant(demo_bundle, demo_model, tmp_path, options)
    calibration = load_bundle_manifest(work).precision.calibration
    assert calibration == "feature cache cache/calib, 3 samples"
    report = check_parity(demo_model, runtime, tuple(a[:2] for a in synthetic_features))
    assert report.waypoint_error < REDUCED_TOLERANCE_M, report.summary()


def test_bf16_weights(demo_bundle: Path, demo_model, tmp_path: Path) -> None:
    work, runtime = _variant(demo_bundle, demo_model, tmp_path, ExportOptions(precision="bf16"))
    manifest = load_bundle_manifest(work)
    assert manifest.precision.perception == "bf16"
    assert "fp32 compute" in manifest.precision.method
    graph = onnx.load(str(work / "perception.onnx")).graph
    bf16 = [i for i in graph.initializer if i.data_type == TensorProto.BFLOAT16]
    assert bf16 and sum(n.op_type == "Cast" for n in graph.node) >= len(bf16)
    # The weights are what became bf16: nearly all of the fp32 graph's weight elements...
    fp32_graph = onnx.load(str(demo_bundle / "perception.onnx")).graph
    fp32_elements = sum(
        _elements(i) for i in fp32_graph.initializer if i.data_type == TensorProto.FLOAT
    )
    bf16_elements = sum(_elements(i) for i in bf16)
    assert bf16_elements >= 0.95 * fp32_elements
    # ...and the file is smaller by most of what they saved (2 of their 4 bytes each), whatever
    # the protobuf framing and the Cast nodes of the onnx release add.
    saved = (demo_bundle / "perception.onnx").stat().st_size - (
        work / "perception.onnx"
    ).stat().st_size
    assert saved >= 0.9 * 2 * bf16_elements
    report = check_parity(demo_model, runtime, random_inputs(demo_model, 2, seed=4))
    assert 0 < report.waypoint_error < REDUCED_TOLERANCE_M, report.summary()


def test_bf16_rounding_is_nearest_even() -> None:
    one_ulp = 2.0**-7  # bf16 keeps 7 mantissa bits
    values = np.array([1.0, 1.0 + one_ulp / 2, 1.0 + 1.5 * one_ulp, -3.0, 0.0], np.float32)
    expected = np.array([1.0, 1.0, 1.0 + 2 * one_ulp, -3.0, 0.0], np.float32)
    np.testing.assert_array_equal(bf16_round(values), expected)
    x = np.random.default_rng(0).normal(size=1000).astype(np.float32)
    rounded = bf16_round(x)
    assert (rounded.view(np.uint32) & 0xFFFF == 0).all()
    assert (np.abs(rounded - x) <= np.abs(x) * 2.0**-8).all()
    assert np.isnan(bf16_round(np.array([np.nan], np.float32)))[0]


def test_random_calibration_and_config_validation(demo_model) -> None:
    samples = random_calibration(demo_model.config.features, 3, seed=0)
    assert [s["status"][0, :4].sum() for s in samples] == [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="calibration_samples must be >= 1"):
        QuantizationConfig(calibration_samples=0)
    with pytest.raises(ValueError, match="calibrate_method"):
        QuantizationConfig(calibrate_method="magic")


def test_int8_decoder_quantizes_every_expert_graph(
    demo_bundle: Path, demo_model, tmp_path: Path
) -> None:
    from artemis.export.build import reduce_decoder_precision
    from artemis.export.bundle import expert_layout

    work = tmp_path / "int8-decoder"
    shutil.copytree(demo_bundle, work)
    (work / "manifest.json").unlink()
    options = ExportOptions(decoder_precision="int8")
    precision = reduce_decoder_precision(work, demo_model.config, options, PrecisionSpec())
    assert precision.decoder == "int8" and precision.perception == "fp32"
    assert "dynamic quantization" in precision.method and precision.decoder_weight_bits == 7
    assert not precision.full_range_int8_decoder
    layout = expert_layout(demo_model.config, dict(zip(DRIVING, range(4))))
    for name in layout.all_names:
        graph = onnx.load(str(work / f"{name}.onnx")).graph
        assert {"MatMulInteger", "DynamicQuantizeLinear"} <= {n.op_type for n in graph.node}, name
        # 7-bit weights: u8×s8 pairs cannot saturate int16 on CPUs without VNNI (AVX2)
        int8 = [
            onnx.numpy_helper.to_array(t)
            for t in graph.initializer
            if t.data_type == TensorProto.INT8
        ]
        assert int8 and max(int(np.abs(w.astype(np.int16)).max()) for w in int8) <= 64, name
    step_ops = {node.op_type for node in onnx.load(str(work / "step_encoder.onnx")).graph.node}
    assert "MatMulInteger" not in step_ops  # only the experts are quantized
    write_manifest(
        work,
        demo_model.config,
        name="artemis-demo",
        version="0",
        command_to_expert=dict(zip(DRIVING, range(4))),
        precision=precision,
        provenance=Provenance(),
    )
    assert load_bundle_manifest(work).precision.decoder == "int8"
    runtime = PlannerRuntime(work, intra_op_threads=1)
    report = check_parity(demo_model, runtime, random_inputs(demo_model, 2, seed=3), proposals=True)
    assert report.waypoint_error < REDUCED_TOLERANCE_M, report.summary()
    assert report.waypoint_error > 0  # really quantized
