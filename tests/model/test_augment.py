"""Ego-acceleration and ego-status dropout: the functions, its config check and its CLI flag (the trainer test is in
test_train.py)."""

from __future__ import annotations

import pytest
import torch

from artemis.core.config import STATUS_ACCELERATION, STATUS_DIM, STATUS_VELOCITY
from artemis.model import train as train_cli
from artemis.model.training.augment import (
    drop_ego_acceleration,
    drop_ego_status,
    step_generator,
)
from artemis.model.training.config import TrainConfig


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


def test_cli_flag_sets_the_train_config() -> None:
    args = train_cli.parser().parse_args(
        ["--data", "D", "--split", "train", "--out", "R", "--acceleration-dropout", "0.5"]
    )
    assert train_cli.train_config_from_args(args).acceleration_dropout == 0.5


def test_status_dropout_zeroes_velocity_and_acceleration_and_keeps_the_command() -> None:
    status = status_batch(4000)
    out = drop_ego_status(status, 0.75, step_generator(0, 0, 0))
    dropped = (out[:, STATUS_VELOCITY] == 0).all(dim=1)
    assert 0.72 < dropped.float().mean().item() < 0.78
    assert (out[dropped, STATUS_ACCELERATION] == 0).all()
    assert torch.equal(out[:, :4], status[:, :4])  # the driving command stays
    assert torch.equal(out[~dropped], status[~dropped])
    assert drop_ego_status(status, 0.0, step_generator(0, 0, 0)) is status
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        drop_ego_status(status, -0.5, step_generator(0, 0, 0))
    with pytest.raises(ValueError, match="status_dropout"):
        TrainConfig(status_dropout=2.0)
    args = train_cli.parser().parse_args(
        ["--data", "D", "--split", "train", "--out", "R", "--status-dropout", "0.75"]
    )
    assert train_cli.train_config_from_args(args).status_dropout == 0.75
