"""Ego-acceleration dropout: the function, its config check, and what the trainer feeds the model."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from artemis.core.config import STATUS_ACCELERATION, STATUS_DIM
from artemis.model import train as train_cli
from artemis.model.config import demo_config
from artemis.model.data.dataset import CachedDataset
from artemis.model.data.random_cache import write_random_cache
from artemis.model.training.augment import drop_ego_acceleration, step_generator
from artemis.model.training.config import TrainConfig
from artemis.model.training.distributed import init_distributed
from artemis.model.training.loop import Trainer


def status_batch(rows: int) -> torch.Tensor:
    return torch.arange(rows * STATUS_DIM, dtype=torch.float32).reshape(rows, STATUS_DIM) + 1.0


def test_dropout_zeroes_only_the_acceleration_of_about_p_of_the_rows() -> None:
    status = status_batch(4000)
    out = drop_ego_acceleration(status, 0.3, step_generator(0, 0, 0))
    dropped = (out[:, STATUS_ACCELERATION] == 0).all(dim=1)
    assert 0.27 < dropped.float().mean().item() < 0.33
    assert torch.equal(out[~dropped], status[~dropped])
    assert torch.equal(out[dropped, :6], status[dropped, :6])
    assert status.min() > 0  # the input is not modified in place


def test_dropout_extremes_and_bad_probabilities() -> None:
    status = status_batch(16)
    assert drop_ego_acceleration(status, 0.0, step_generator(0, 0, 0)) is status
    assert (drop_ego_acceleration(status, 1.0, step_generator(0, 0, 0))[:, 6:] == 0).all()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        drop_ego_acceleration(status, 1.5, step_generator(0, 0, 0))
    with pytest.raises(ValueError, match="acceleration_dropout"):
        TrainConfig(acceleration_dropout=-0.1)


def test_the_draw_depends_only_on_seed_step_and_rank() -> None:
    status = status_batch(256)

    def mask(seed: int, step: int, rank: int) -> torch.Tensor:
        out = drop_ego_acceleration(status, 0.5, step_generator(seed, step, rank))
        return out[:, 6] == 0

    assert torch.equal(mask(0, 7, 0), mask(0, 7, 0))
    assert not torch.equal(mask(0, 7, 0), mask(0, 8, 0))
    assert not torch.equal(mask(0, 7, 0), mask(1, 7, 0))
    assert not torch.equal(mask(0, 7, 0), mask(0, 7, 1))


def test_the_trainer_feeds_the_model_the_dropped_status(tmp_path: Path) -> None:
    config = demo_config()
    write_random_cache(tmp_path / "cache", "train", config.features, 4, seed=0)
    train_set = CachedDataset(tmp_path / "cache", "train", config.features)
    cfg = TrainConfig(
        steps_perception=1,
        steps_e2e=1,
        batch_size=4,
        warmup_steps=0,
        val_every=0,
        checkpoint_every=0,
        progress=False,
        acceleration_dropout=1.0,
    )
    trainer = Trainer(config, cfg, train_set, tmp_path / "run", init_distributed("cpu"))
    seen: list[torch.Tensor] = []
    trainer.model.register_forward_pre_hook(
        lambda _module, _args, kwargs: seen.append(kwargs["status"].clone()), with_kwargs=True
    )
    trainer.run()
    assert len(seen) == 2
    assert all((s[:, STATUS_ACCELERATION] == 0).all() for s in seen)
    assert all(s[:, :6].abs().sum() > 0 for s in seen)
    assert all(train_set[i]["status"][6:].abs().sum() > 0 for i in range(4))


def test_cli_flag_sets_the_train_config() -> None:
    args = train_cli.parser().parse_args(
        ["--data", "D", "--split", "train", "--out", "R", "--acceleration-dropout", "0.5"]
    )
    assert train_cli.train_config_from_args(args).acceleration_dropout == 0.5
