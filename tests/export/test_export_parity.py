"""The onnxruntime pipeline plans what the PyTorch model plans (demo config, random weights)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from artemis.export.build import ExportOptions, export_bundle
from artemis.export.parity import (
    FP32_TOLERANCE_M,
    calibrate_batchnorm,
    check_parity,
    compare,
    random_inputs,
    torch_reference,
)
from artemis.model.checkpoint import build_model
from artemis.model.config import demo_config
from artemis.model.moe import command_route_mask
from artemis.service.runtime import PlannerRuntime, sample_noise

TOLERANCE_M = 1e-4


@pytest.fixture(scope="module")
def runtime(demo_bundle: Path) -> PlannerRuntime:
    return PlannerRuntime(demo_bundle, intra_op_threads=1)


@pytest.mark.parametrize("batch", [1, 4])
def test_parity_random_inputs(runtime: PlannerRuntime, demo_model, batch: int) -> None:
    report = check_parity(
        demo_model, runtime, random_inputs(demo_model, batch, seed=batch), samples=2, seed=3
    )
    assert set(report.max_abs) == {
        "trajectory",
        "initial_trajectory",
        "sigma",
        "router_weights",
        "proposals",
        "samples",
    }
    assert report.waypoint_error <= TOLERANCE_M, report.summary()
    assert report.topk_equal, report.summary()
    assert report.ok, report.summary()


def test_result_shapes_and_routing(runtime: PlannerRuntime, demo_model) -> None:
    camera, lidar, status = random_inputs(demo_model, 3, seed=11)
    result = runtime.plan(camera, lidar, status, proposals=True, samples=2, seed=5)
    assert result.trajectory.shape == (3, 8, 3)
    assert result.initial_trajectory.shape == (3, 8, 3)
    assert result.sigma.shape == (3, 8, 3) and (result.sigma > 0).all()
    assert result.router_weights.shape == (3, 8, 5)
    np.testing.assert_allclose(result.router_weights.sum(-1), 1.0, atol=1e-5)
    assert result.topk_indices.shape == (3, 8, 2) and result.topk_indices.dtype == np.int64
    assert (result.topk_indices[..., 0] != result.topk_indices[..., 1]).all()
    assert result.proposals.shape == (3, 5, 8, 3)
    assert result.samples.shape == (3, 2, 8, 3)
    assert set(result.timings_ms) == {"perception", "bev_kv", "decoder", "refinement", "total"}
    again = runtime.plan(camera, lidar, status, proposals=True, samples=2, seed=5)
    np.testing.assert_array_equal(again.samples, result.samples)
    other = runtime.plan(camera, lidar, status, samples=2, seed=6)
    assert not np.allclose(other.samples, result.samples)
    assert runtime.plan(camera, lidar, status).proposals is None


def test_command_routing_ties_break_the_same_way(runtime: PlannerRuntime, demo_model) -> None:
    """A one-hot (command) mask leaves 4 experts tied at weight 0 for the second top-k slot:
    both pipelines must pick the lowest index."""
    camera, lidar, status = random_inputs(demo_model, 4, seed=21)
    command = np.array([0, 1, 2, 3])
    result = runtime.plan(camera, lidar, status, command=command)
    status_for_command = np.zeros_like(status)
    status_for_command[np.arange(4), command] = 1.0
    mask = command_route_mask(
        torch.from_numpy(status_for_command), demo_model.config.planner, demo_model.num_experts
    )
    with torch.no_grad():
        out = demo_model(
            torch.from_numpy(camera), torch.from_numpy(lidar), torch.from_numpy(status), mask
        )
    expected_first = np.array(demo_model.config.planner.command_experts)[command]
    assert (result.topk_indices[..., 0] == expected_first[:, None]).all()
    np.testing.assert_array_equal(result.topk_indices, out["topk_indices"].numpy())
    np.testing.assert_allclose(result.trajectory, out["trajectory"].numpy(), atol=TOLERANCE_M)


def test_parity_of_routed_and_sampled_runs_without_proposals(
    runtime: PlannerRuntime, demo_model
) -> None:
    """Without proposals an expert can be needed by the routed rows alone: its block is a
    strict subset of the rows (the sparse dispatch's gather path)."""
    report = check_parity(
        demo_model,
        runtime,
        random_inputs(demo_model, 2, seed=17),
        proposals=False,
        samples=2,
        seed=4,
    )
    assert report.ok, report.summary()
    result = runtime.plan(*random_inputs(demo_model, 2, seed=17), samples=2, seed=4)
    # 2 samples × (1 routed + 2 sampled runs) × 8 steps on the shared expert, each row on
    # its top-2 private experts
    assert result.expert_rows["shared_0"] == 6 * 8
    private = sum(v for k, v in result.expert_rows.items() if k.startswith("expert_"))
    assert private == 6 * 8 * 2


def test_sampled_runs_use_the_documented_noise(runtime: PlannerRuntime, demo_model) -> None:
    """Sample s of item b uses noise[:, s, b] of sample_noise(default_rng(seed), ...)."""
    camera, lidar, status = random_inputs(demo_model, 2, seed=31)
    result = runtime.plan(camera, lidar, status, samples=3, seed=9)
    noise = sample_noise(np.random.default_rng(9), 3, 8, 2)
    with torch.no_grad():
        out = demo_model(
            torch.from_numpy(camera[1:]),
            torch.from_numpy(lidar[1:]),
            torch.from_numpy(status[1:]),
            noise=torch.from_numpy(noise[:, 2, 1:].transpose(1, 0, 2).copy()),
        )
    np.testing.assert_allclose(result.samples[1, 2], out["trajectory"][0].numpy(), atol=TOLERANCE_M)


def test_compare_catches_a_difference(runtime: PlannerRuntime, demo_model) -> None:
    inputs = random_inputs(demo_model, 2, seed=41)
    result = runtime.plan(*inputs, proposals=True)
    reference = torch_reference(demo_model, *inputs, proposals=True)
    assert compare(result, reference).ok
    reference["proposals"][1, 3, 5, 0] += 1e-3
    reference["topk_indices"][0, 2] = reference["topk_indices"][0, 2][::-1].copy()
    report = compare(result, reference)
    assert not report.ok and not report.topk_equal
    assert report.max_abs["proposals"] == pytest.approx(1e-3, rel=1e-2)


def test_runtime_rejects_bad_inputs(runtime: PlannerRuntime, demo_model) -> None:
    camera, lidar, status = random_inputs(demo_model, 2, seed=51)
    with pytest.raises(ValueError, match=r"camera must have shape \[B, 3, 64, 256\]"):
        runtime.plan(camera[:, :, :32], lidar, status)
    with pytest.raises(ValueError, match="batch sizes differ"):
        runtime.plan(camera, lidar[:1], status)
    with pytest.raises(ValueError, match="status contains non-finite"):
        runtime.plan(camera, lidar, np.full_like(status, np.nan))
    with pytest.raises(ValueError, match="lidar must be a float array"):
        runtime.plan(camera, lidar.astype(np.int32), status)
    with pytest.raises(ValueError, match="samples must be >= 0"):
        runtime.plan(camera, lidar, status, samples=-1)
    with pytest.raises(ValueError, match=r"command indices must be in 0\.\.3"):
        runtime.plan(camera, lidar, status, command=np.array([0, 4]))


def test_warmup_and_feature_config(runtime: PlannerRuntime, demo_model) -> None:
    runtime.warmup()
    assert runtime.feature_config == demo_model.config.features
    assert len(runtime.digest) == 64


@pytest.mark.parametrize("batch", [1, 4])
def test_parity_on_synthetic_scenes(
    runtime: PlannerRuntime, demo_model, synthetic_features, batch: int
) -> None:
    """Real features of generated NAVSIM-format scenes (rendered cameras, LiDAR, ego state)."""
    camera, lidar, status = (a[:batch] for a in synthetic_features)
    assert lidar.sum() > 0 and camera.std() > 0
    report = check_parity(demo_model, runtime, (camera, lidar, status), samples=1, seed=1)
    assert report.ok, report.summary()


def test_a_chaotic_model_is_bounded_by_its_own_sensitivity(tmp_path: Path) -> None:
    """Random weights with a raw Gaussian head (σ of metres, as after a few training steps):
    its sampled plans are chaotic, so PyTorch alone moves them by decimetres under a 1e-6
    jitter of the features. The export passes on that bound (and says so), while another
    model's plans against the same graphs still fail."""
    torch.manual_seed(0)
    model = calibrate_batchnorm(build_model(demo_config())).eval()
    result = export_bundle(model, tmp_path / "bundle", ExportOptions())
    parity = result.parity
    assert parity.ok and "samples" in parity.loosened, parity.summary()
    assert parity.sensitivity["samples"] > 10 * FP32_TOLERANCE_M
    assert parity.max_abs["router_weights"] <= FP32_TOLERANCE_M
    assert "bounded by PyTorch's own sensitivity" in parity.summary()
    assert result.manifest.parity["torch_sensitivity_samples"] == parity.sensitivity["samples"]
    other = calibrate_batchnorm(build_model(demo_config())).eval()
    runtime = PlannerRuntime(tmp_path / "bundle", intra_op_threads=1, provider="cpu")
    wrong = check_parity(other, runtime, random_inputs(model, 2), samples=1)
    assert not wrong.ok, wrong.summary()
