"""Export test helpers shared by tests/export (importable because tests/ is on sys.path)."""

from __future__ import annotations

import torch

from artemis.export.parity import calm_gaussian_head
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig

PERTURBATION_STD = 0.02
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
