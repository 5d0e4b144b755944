"""Execution provider and precision per graph group: resolution, fallbacks, what is reported."""

from __future__ import annotations

import json
import logging
import platform
import shutil
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_bundle import wait_ready

from artemis.core.manifest import ExecutionPlan, ExecutionSpec, PrecisionSpec
from artemis.service import execution
from artemis.service.app import create_app
from artemis.service.execution import (
    CPU_PROVIDER,
    OPENVINO_PROVIDER,
    X86_MACHINES,
    ExecutionError,
    Resolved,
    cpu_flags,
    cpu_has_bf16,
    int8_saturation_warning,
    openvino_installed,
    resolve_execution,
    session_providers,
)
from artemis.service.logging import LOGGER_NAME
from artemis.service.runtime import PlannerRuntime
from artemis.service.settings import ServiceSettings

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "bundles" / "artemis-demo"
OV_BF16 = ExecutionSpec(provider="openvino", precision="bf16")
PLAN = ExecutionPlan(perception=OV_BF16, decoder=ExecutionSpec(provider="openvino"))


def test_the_plan_runs_where_the_machine_can() -> None:
    resolved = resolve_execution(PLAN, openvino=True, bf16=True)
    assert resolved["perception"] == Resolved("openvino", "bf16")
    assert resolved["decoder"] == Resolved("openvino", "fp32")
    assert resolved["refinement"] == Resolved("cpu", "fp32")


def test_auto_falls_back_with_the_reason() -> None:
    no_openvino = resolve_execution(PLAN, openvino=False, bf16=True)
    assert no_openvino["perception"].provider == "cpu"
    assert no_openvino["perception"].fallback == "onnxruntime-openvino is not installed"
    no_bf16 = resolve_execution(PLAN, openvino=True, bf16=False)
    assert no_bf16["perception"] == Resolved(
        "openvino", "fp32", "this CPU has neither AMX-BF16 nor AVX512-BF16"
    )
    assert no_bf16["decoder"].fallback is None


def test_explicit_requests_override_the_plan_or_fail_loudly() -> None:
    cpu = resolve_execution(PLAN, provider="cpu", openvino=True, bf16=True)
    assert {r.provider for r in cpu.values()} == {"cpu"}
    assert {r.precision for r in cpu.values()} == {"fp32"}
    everything = resolve_execution(
        ExecutionPlan(), provider="openvino", precision="bf16", openvino=True, bf16=True
    )
    assert set(everything.values()) == {Resolved("openvino", "bf16")}
    with pytest.raises(ExecutionError, match="onnxruntime-openvino is not installed"):
        resolve_execution(PLAN, provider="openvino", openvino=False, bf16=True)
    with pytest.raises(ExecutionError, match="neither AMX-BF16 nor AVX512-BF16"):
        resolve_execution(PLAN, provider="openvino", precision="bf16", openvino=True, bf16=False)
    with pytest.raises(ExecutionError, match="needs --provider openvino"):
        resolve_execution(PLAN, provider="cpu", precision="bf16", openvino=True, bf16=True)
    with pytest.raises(ExecutionError, match="provider 'gpu'"):
        resolve_execution(PLAN, provider="gpu")


def test_session_providers() -> None:
    assert session_providers(Resolved("cpu", "fp32"), 2) == [CPU_PROVIDER]
    (name, options), fallback = session_providers(Resolved("openvino", "bf16"), 2)
    assert (name, fallback) == (OPENVINO_PROVIDER, CPU_PROVIDER)
    assert options["num_of_threads"] == "2"
    assert json.loads(options["load_config"])["CPU"]["INFERENCE_PRECISION_HINT"] == "bf16"


def test_cpu_flags_are_read_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n\n")
    assert {"amx_bf16", "avx2"} <= cpu_flags(info)
    assert cpu_has_bf16({"avx512_bf16"}) and not cpu_has_bf16({"avx512f", "avx2"})
    assert cpu_flags(tmp_path / "missing") == set()


def test_a_full_range_int8_decoder_is_flagged_on_a_cpu_without_vnni() -> None:
    old = PrecisionSpec(decoder="int8")  # exported before the weight range was recorded
    new = PrecisionSpec(decoder="int8", decoder_weight_bits=7)
    avx2 = {"avx2", "fma"}
    warning = int8_saturation_warning(old, avx2, "x86_64")
    assert warning and "VNNI" in warning and "re-export" in warning
    assert int8_saturation_warning(
        PrecisionSpec(decoder="int8", decoder_weight_bits=8), avx2, "x86_64"
    )
    assert int8_saturation_warning(new, avx2, "x86_64") is None
    assert int8_saturation_warning(old, avx2 | {"avx512_vnni"}, "x86_64") is None
    assert int8_saturation_warning(old, avx2 | {"amx_int8"}, "x86_64") is None
    assert int8_saturation_warning(old, set(), "aarch64") is None
    assert int8_saturation_warning(PrecisionSpec(), avx2, "x86_64") is None  # fp32 decoder
    runtime = PlannerRuntime(DEMO, intra_op_threads=1)  # the shipped bundle: fp32 decoder
    assert runtime.warnings == [] and runtime.serving_info()["warnings"] == []


@pytest.mark.skipif(platform.machine().lower() not in X86_MACHINES, reason="x86 kernels only")
def test_the_service_warns_of_a_full_range_int8_decoder_without_vnni(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(DEMO, bundle)
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["precision"]["decoder"] = "int8"  # as bundles exported before 7-bit weights say
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    monkeypatch.setattr(execution, "cpu_flags", lambda: {"avx2", "fma"})  # an AVX2-only CPU
    settings = ServiceSettings(bundle=bundle, threads=1, expert_parallelism=1)
    with (
        caplog.at_level(logging.WARNING, logger=LOGGER_NAME),
        TestClient(create_app(settings)) as client,
    ):
        wait_ready(client)  # the warm-up is done before the app stops
        warnings = client.get("/model").json()["serving"]["warnings"]
    assert len(warnings) == 1 and "VNNI" in warnings[0]
    assert "re-export" in caplog.text


@pytest.mark.skipif(openvino_installed(), reason="checks the plain onnxruntime fallback")
def test_runtime_reports_what_really_runs() -> None:
    runtime = PlannerRuntime(DEMO, intra_op_threads=1, plan=PLAN)
    info = runtime.serving_info()
    assert info["layout"] == "sparse-moe"
    assert info["execution"]["perception"] == {
        "provider": "cpu",
        "precision": "fp32",
        "fallback": "onnxruntime-openvino is not installed",
    }
    assert set(info["session_providers"]["expert_0"]) == {CPU_PROVIDER}
    assert info["spinning"] is False


def random_inputs(
    runtime: PlannerRuntime, seed: int, command: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random camera and LiDAR features and a status with driving command ``command``."""
    rng = np.random.default_rng(seed)
    camera = rng.random((1, *runtime.camera_shape), dtype=np.float32)
    lidar = rng.random((1, *runtime.lidar_shape), dtype=np.float32)
    status = np.zeros((1, 8), dtype=np.float32)
    status[0, command] = 1.0
    return camera, lidar, status


def test_thread_tuning_keeps_the_fastest_and_plans_the_same() -> None:
    runtime = PlannerRuntime(DEMO, intra_op_threads=2)
    camera, lidar, status = random_inputs(runtime, seed=0, command=1)
    before = runtime.plan(camera, lidar, status).trajectory
    timings = runtime.tune_threads((2, 1), plans=2)
    assert set(timings) == {"perception", "decoder", "refinement"}
    for group, by_count in timings.items():
        assert set(by_count) == {1, 2} and all(t > 0 for t in by_count.values())
        assert runtime.group_threads[group] == min(by_count, key=by_count.get)
    assert runtime.serving_info()["intra_op_threads"] == runtime.group_threads
    np.testing.assert_allclose(runtime.plan(camera, lidar, status).trajectory, before, atol=1e-5)


def test_expert_parallelism_tuning_keeps_the_fastest_and_plans_the_same() -> None:
    runtime = PlannerRuntime(DEMO, intra_op_threads=1)
    camera, lidar, status = random_inputs(runtime, seed=1, command=0)
    before = runtime.plan(camera, lidar, status, proposals=True)
    assert runtime.blocks_per_step == runtime.top_k + runtime.manifest.experts.num_shared
    timings = runtime.tune_expert_parallelism((1, runtime.blocks_per_step), plans=2)
    assert set(timings) == {1, runtime.blocks_per_step} and all(t > 0 for t in timings.values())
    assert runtime.expert_parallelism == min(timings, key=timings.get)
    assert runtime.serving_info()["expert_parallelism"] == runtime.expert_parallelism
    # plans with proposals have their own setting, tuned on plans with proposals
    runtime.set_expert_parallelism(1)
    wide = runtime.tune_expert_parallelism((1, runtime.blocks_per_step), plans=2, wide=True)
    assert runtime.wide_expert_parallelism == min(wide, key=wide.get)
    assert runtime.expert_parallelism == 1
    assert runtime.serving_info()["expert_parallelism_proposals"] == runtime.wide_expert_parallelism
    runtime.set_expert_parallelism(runtime.blocks_per_step)
    assert (
        runtime.expert_pool(wide=False) is not None and runtime.expert_pool(wide=True) is not None
    )
    after = runtime.plan(camera, lidar, status, proposals=True)
    np.testing.assert_array_equal(after.trajectory, before.trajectory)
    np.testing.assert_array_equal(after.proposals, before.proposals)
    with pytest.raises(ValueError, match="expert_parallelism must be >= 1"):
        runtime.set_expert_parallelism(0)
