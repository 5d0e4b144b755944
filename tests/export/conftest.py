"""One demo checkpoint (random, perturbed weights) exported once per session through the CLI."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from artemis.export.cli import main as export_main
from artemis.model.artemis_model import ArtemisModel
from artemis.model.checkpoint import save_checkpoint
from artemis.model.config import ArtemisConfig, demo_config

CHECKPOINT_SEED = 7
PERTURBATION_STD = 0.02


def perturbed_model(config: ArtemisConfig, seed: int = 0) -> ArtemisModel:
    """Random weights where every parameter tensor is distinct (zero-initialised heads and
    all-ones norms included), so parity exercises every module and the expert-weight test
    can tell one expert's weights from another's."""
    torch.manual_seed(seed)
    model = ArtemisModel(config)
    with torch.no_grad():
        for param in model.parameters():
            param.add_(PERTURBATION_STD * torch.randn_like(param))
    return model.eval()


@pytest.fixture(scope="session")
def checkpoint_seed() -> int:
    return CHECKPOINT_SEED


@pytest.fixture(scope="session")
def demo_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("checkpoint") / "demo.pt"
    save_checkpoint(
        path,
        model=perturbed_model(demo_config()),
        config=demo_config(),
        optimizer=None,
        scheduler=None,
        step=0,
        stage="end_to_end",
        data_position={},
        rng=[],
        seed=CHECKPOINT_SEED,
    )
    return path


@pytest.fixture(scope="session")
def demo_model(demo_checkpoint: Path) -> ArtemisModel:
    from artemis.export.build import model_from_checkpoint, read_checkpoint

    return model_from_checkpoint(read_checkpoint(demo_checkpoint), demo_checkpoint)


@pytest.fixture(scope="session")
def demo_bundle(demo_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``artemis export --checkpoint C --out DIR`` on the demo checkpoint."""
    out = tmp_path_factory.mktemp("bundles") / "demo"
    code = export_main(
        ["--checkpoint", str(demo_checkpoint), "--out", str(out), "--data", "random weights"]
    )
    assert code == 0
    return out
