"""Export test helpers shared by tests/export (importable because tests/ is on sys.path)."""

from __future__ import annotations

import torch

from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig

PERTURBATION_STD = 0.02
CALM_SIGMA_BIAS = -3.5  # softplus(-3.5) · 32 m ≈ 1 m
# Figures the CLI export records in the test bundle's manifest (``artemis export --scores``).
EXPORT_SCORES = {"val_ade_m": 1.25, "pdms": 0.5}


def perturbed_model(config: ArtemisConfig, seed: int = 0) -> ArtemisModel:
    """Random weights where every parameter tensor is distinct (zero-initialised heads and
    all-ones norms included), so parity exercises every module and the expert-weight test
    can tell one expert's weights from another's."""
    torch.manual_seed(seed)
    model = ArtemisModel(config)
    with torch.no_grad():
        for param in model.parameters():
            param.add_(PERTURBATION_STD * torch.randn_like(param))
    return calm_gaussian_head(model).eval()


def calm_gaussian_head(model: ArtemisModel) -> ArtemisModel:
    """Bring a random Gaussian head's waypoints and σ to a trained head's range (metres).

    The head emits x, y and σ in units of ``waypoint_scale`` (32 m); with random weights that
    means plans hundreds of metres long and σ of tens of metres, where the sampled and refined
    plans become chaotic and no two float pipelines agree to 1e-4 m. A trained checkpoint is
    well inside that range (the shipped demo bundle's export parity is ~5e-6 m).
    """
    head = model.planner.head
    with torch.no_grad():
        head.out.weight[:2] /= head.scale[:2, None]
        head.out.bias[:2] /= head.scale[:2]
        head.out.weight[3:5] /= head.scale[:2, None]
        head.out.bias[3:5] = CALM_SIGMA_BIAS
    return model
