"""Parity: the onnxruntime pipeline must plan what the PyTorch model plans.

:func:`torch_reference` runs the model's own ``forward`` / ``propose`` on the same inputs, route
masks and noise the runtime uses (:class:`artemis.core.plan.PlanOptions`, whose samples' noise
both draw from :func:`artemis.core.plan.sample_noise`), and
:func:`compare` reports the largest absolute difference per output plus whether the top-k
indices agree exactly.

The bound per output is :data:`FP32_TOLERANCE_M`, or :data:`SENSITIVITY_MARGIN` times how far
PyTorch's own plan moves when the camera and LiDAR features move by :data:`INPUT_JITTER`
(about an fp32 rounding of accumulated op order), whichever is larger. A trained model moves
by ~1e-5 m (the shipped demo checkpoint: at most 1.5e-5 m), so its bounds stay near the fixed
one; a barely trained one can be chaotic where it samples (a σ of metres fed back through
eight autoregressive steps), and there no two float pipelines agree to 1e-4 m, so the bound is
PyTorch's own reproducibility instead. An export bug moves plans by far more than either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from artemis.core.config import STATUS_DIM
from artemis.core.plan import PlanOptions
from artemis.service.runtime import PlannerRuntime, PlanResult

FP32_TOLERANCE_M = 1e-4  # waypoints, metres (issue 4)
INPUT_JITTER = 1e-6  # relative move of the features for PyTorch's own sensitivity
SENSITIVITY_MARGIN = 10.0
CALM_SIGMA_BIAS = -3.5  # softplus(-3.5) · 32 m ≈ 1 m
COMPARED = ("trajectory", "initial_trajectory", "sigma", "router_weights", "proposals", "samples")


@dataclass
class ParityReport:
    """Max |onnx − torch| per output; ``topk_agreement``: share of routed top-k indices equal."""

    batch: int
    max_abs: dict[str, float] = field(default_factory=dict)
    topk_agreement: float = 1.0
    tolerance: float = FP32_TOLERANCE_M
    #: How far PyTorch's own outputs move under :data:`INPUT_JITTER` (empty: not measured).
    sensitivity: dict[str, float] = field(default_factory=dict)
    #: PyTorch's own top-k agreement under the jitter (1.0: routing is stable there).
    topk_floor: float = 1.0

    @property
    def topk_equal(self) -> bool:
        return self.topk_agreement == 1.0

    def bound(self, key: str) -> float:
        """The largest |Δ| accepted for ``key``: the tolerance or PyTorch's own sensitivity."""
        return max(self.tolerance, SENSITIVITY_MARGIN * self.sensitivity.get(key, 0.0))

    @property
    def waypoint_error(self) -> float:
        keys = ("trajectory", "initial_trajectory", "proposals", "samples")
        return max(self.max_abs.get(k, 0.0) for k in keys)

    @property
    def ok(self) -> bool:
        topk = self.topk_agreement >= min(1.0, self.topk_floor)
        return topk and all(v <= self.bound(k) for k, v in self.max_abs.items())

    @property
    def loosened(self) -> list[str]:
        """Outputs whose bound is PyTorch's own sensitivity, not the fixed tolerance."""
        return [k for k in self.max_abs if self.bound(k) > self.tolerance]

    def summary(self) -> str:
        parts = ", ".join(f"{k} {v:.2e}" for k, v in self.max_abs.items())
        text = f"batch {self.batch}: max |Δ| {parts}; top-k agreement {self.topk_agreement:.3f}"
        if self.loosened:
            bounds = ", ".join(f"{k} {self.bound(k):.2e}" for k in self.loosened)
            text += f"; bounded by PyTorch's own sensitivity: {bounds}"
        return text

    def as_dict(self) -> dict[str, float]:
        return {
            **{f"max_abs_{k}": v for k, v in self.max_abs.items()},
            **{f"torch_sensitivity_{k}": v for k, v in self.sensitivity.items()},
            "topk_agreement": self.topk_agreement,
        }


def calibrate_batchnorm(
    model: nn.Module, batch: int = 2, rounds: int = 2, seed: int = 1
) -> nn.Module:
    """Set every BatchNorm's running statistics to those of random inputs (as training would).

    With the default running stats (mean 0, var 1) a random ResNet-34's activations grow
    block after block (BEV tokens in the thousands), the planner's cross-attention over them
    saturates to a hard argmax, and a 1e-6 relative change of the input moves a waypoint by
    decimetres even in PyTorch alone: no two float pipelines can then agree. Normalised
    activations make the random paper model as well conditioned as a trained one. For
    random-weight models only (tests, benchmarks); a trained checkpoint has its own stats.
    """
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    momenta = [norm.momentum for norm in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average over the calibration batches
        norm.train()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for _ in range(rounds):
            camera = torch.rand(batch, *model.perception.camera_shape, generator=generator)
            lidar = torch.rand(batch, *model.perception.lidar_shape, generator=generator)
            model.perception(camera, lidar)
    for norm, momentum in zip(norms, momenta):
        norm.momentum = momentum
        norm.eval()
    return model


def calm_gaussian_head(model: nn.Module) -> nn.Module:
    """Bring a random Gaussian head's waypoints and σ to a trained head's range (metres).

    The head emits x, y and σ in units of ``waypoint_scale`` (32 m); with random weights that
    means plans hundreds of metres long and σ of tens of metres, where the sampled and refined
    plans become chaotic and no two float pipelines agree to 1e-4 m. A trained checkpoint is
    well inside that range (the shipped demo bundle's export parity is ~5e-6 m). For
    random-weight models only (tests, benchmarks). The Transfuser-style planner has no
    Gaussian head and is returned as it is.
    """
    if model.planner.config.kind == "transfuser":
        return model
    head = model.planner.head
    with torch.no_grad():
        head.out.weight[:2] /= head.scale[:2, None]
        head.out.bias[:2] /= head.scale[:2]
        head.out.weight[3:5] /= head.scale[:2, None]
        head.out.bias[3:5] = CALM_SIGMA_BIAS
    return model


def random_inputs(
    model: nn.Module, batch: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform camera / LiDAR features and a valid status (one-hot command, random motion)."""
    rng = np.random.default_rng(seed)
    camera = rng.random((batch, *model.perception.camera_shape), dtype=np.float32)
    lidar = rng.random((batch, *model.perception.lidar_shape), dtype=np.float32)
    status = np.zeros((batch, STATUS_DIM), dtype=np.float32)
    status[np.arange(batch), rng.integers(0, 4, batch)] = 1.0
    status[:, 4:] = rng.normal(0.0, 2.0, (batch, 4))
    return camera, lidar, status


@torch.no_grad()
def torch_reference(
    model: nn.Module,
    camera: np.ndarray,
    lidar: np.ndarray,
    status: np.ndarray,
    *,
    proposals: bool = False,
    samples: int = 0,
    seed: int | None = None,
) -> dict[str, np.ndarray]:
    """The PyTorch model's plan for the same request (eval mode, its configured dispatch),
    with the :class:`~artemis.core.plan.PlanOptions` ``proposals``, ``samples`` and ``seed``."""
    options = PlanOptions(proposals=proposals, samples=samples, seed=seed)
    model = model.eval()
    cam, lid, st = (torch.from_numpy(np.ascontiguousarray(a)) for a in (camera, lidar, status))
    out = model.propose(cam, lid, st) if options.proposals else model(cam, lid, st)
    result = {k: v.numpy() for k, v in out.items() if isinstance(v, torch.Tensor)}
    if options.samples:
        samples, batch, steps = options.samples, st.shape[0], model.planner.config.num_steps
        noise = options.noise(steps, batch)
        noise = noise.transpose(1, 2, 0, 3).reshape(samples * batch, steps, -1)

        def tile(x: torch.Tensor) -> torch.Tensor:
            return x.repeat(samples, *([1] * (x.ndim - 1)))

        sampled = model(tile(cam), tile(lid), tile(st), noise=torch.from_numpy(noise))
        trajectory = sampled["trajectory"].numpy().reshape(samples, batch, steps, -1)
        result["samples"] = trajectory.swapaxes(0, 1)
    return result


def jittered(
    inputs: tuple[np.ndarray, np.ndarray, np.ndarray], seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera and LiDAR features moved by ±:data:`INPUT_JITTER` of each value (status kept:
    its one-hot command must stay exact)."""
    rng = np.random.default_rng(seed)
    camera, lidar, status = inputs

    def move(x: np.ndarray) -> np.ndarray:
        sign = rng.choice(np.array([-1.0, 1.0], dtype=np.float32), size=x.shape)
        return (x * (1 + INPUT_JITTER * sign)).astype(np.float32)

    return move(camera), move(lidar), status


def max_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Max |a − b|, computed in float64."""
    return float(np.abs(a.astype(np.float64) - b).max())


def max_differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Max |a − b| of every compared output both have."""
    return {k: max_abs_difference(a[k], b[k]) for k in COMPARED if k in a and k in b}


def compare(
    result: PlanResult, reference: dict[str, np.ndarray], tolerance: float = FP32_TOLERANCE_M
) -> ParityReport:
    """Differences between a runtime :class:`PlanResult` and a :func:`torch_reference`."""
    report = ParityReport(batch=result.trajectory.shape[0], tolerance=tolerance)
    for key in COMPARED:
        ours = getattr(result, key)
        if ours is None or key not in reference:
            continue
        theirs = reference[key]
        if ours.shape != theirs.shape:
            raise ValueError(f"{key}: runtime shape {ours.shape} != torch shape {theirs.shape}")
        report.max_abs[key] = max_abs_difference(ours, theirs)
    if result.topk_indices.shape != reference["topk_indices"].shape:
        raise ValueError("top-k indices of the runtime and torch differ in shape")
    report.topk_agreement = float(np.mean(result.topk_indices == reference["topk_indices"]))
    return report


def check_parity(
    model: nn.Module,
    runtime: PlannerRuntime,
    inputs: tuple[np.ndarray, np.ndarray, np.ndarray],
    *,
    proposals: bool = True,
    samples: int = 0,
    seed: int | None = 0,
    tolerance: float = FP32_TOLERANCE_M,
) -> ParityReport:
    """Plan ``inputs`` with both and compare (proposals and samples included when asked), with
    PyTorch's own sensitivity measured on jittered inputs (see the module docstring)."""
    camera, lidar, status = inputs
    options = PlanOptions(proposals=proposals, samples=samples, seed=seed).as_kwargs()
    result = runtime.plan(camera, lidar, status, **options)
    reference = torch_reference(model, camera, lidar, status, **options)
    moved = torch_reference(model, *jittered(inputs), **options)
    report = compare(result, reference, tolerance)
    report.sensitivity = max_differences(reference, moved)
    report.topk_floor = float(np.mean(reference["topk_indices"] == moved["topk_indices"]))
    return report
