"""Staged training: schedule, metrics, checkpoints, interrupt + resume, CLI and plot."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from artemis.core.config import STATUS_ACCELERATION
from artemis.model import train as train_cli
from artemis.model.checkpoint import CheckpointError, load_checkpoint, load_model
from artemis.model.config import ArtemisConfig, demo_config
from artemis.model.data.dataset import CachedDataset
from artemis.model.data.random_cache import write_random_cache
from artemis.model.training.config import TrainConfig
from artemis.model.training.distributed import init_distributed
from artemis.model.training.loop import Trainer
from artemis.model.training.metrics import read_metrics
from artemis.model.training.schedule import lr_factor

CONFIG: ArtemisConfig = demo_config()
TRAIN = TrainConfig(
    steps_perception=2,
    steps_e2e=2,
    batch_size=4,
    warmup_steps=1,
    val_every=0,
    checkpoint_every=0,
    progress=False,
)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache")
    write_random_cache(root, "train", CONFIG.features, 8, seed=0)
    write_random_cache(root, "val", CONFIG.features, 3, seed=1)
    write_random_cache(root, "extra", CONFIG.features, 2, seed=2, token_prefix="extra")
    return root


def make_trainer(cache: Path, run: Path, cfg: TrainConfig = TRAIN, resume: bool = False) -> Trainer:
    train_set = CachedDataset(cache, "train", CONFIG.features)
    val_set = CachedDataset(cache, "val", CONFIG.features)
    return Trainer(CONFIG, cfg, train_set, run, init_distributed("cpu"), val_set, resume=resume)


def test_lr_schedule_warms_up_then_decays_to_the_floor() -> None:
    cfg = TrainConfig(warmup_steps=10, min_lr_ratio=0.05)
    factors = [lr_factor(s, 100, cfg) for s in range(101)]
    assert all(a < b for a, b in itertools.pairwise(factors[:11]))
    assert factors[10] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(factors[10:]))
    assert factors[100] == pytest.approx(0.05)
    assert lr_factor(50, 100, TrainConfig(warmup_steps=10, schedule="constant")) == 1.0


def test_train_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="unknown field"):
        TrainConfig.from_dict({"learning_rate": 1.0})


def test_two_stages_log_metrics_validate_and_checkpoint(cache: Path, tmp_path: Path) -> None:
    trainer = make_trainer(cache, tmp_path / "run")
    summary = trainer.run()
    assert summary == {"step": 4, "interrupted": False, "val": summary["val"]}
    records = read_metrics(tmp_path / "run")
    train = [r for r in records if r["kind"] == "train"]
    assert [r["stage"] for r in train] == ["perception"] * 2 + ["end_to_end"] * 2
    assert "loss/trajectory" not in train[0] and "loss/trajectory" in train[-1]
    assert "loss/nll" in train[-1] and train[0]["lr"] == pytest.approx(1e-4)
    val = [r for r in records if r["kind"] == "val"]
    assert [r["step"] for r in val] == [2, 4] and all(r["samples"] == 3 for r in val)
    assert val[-1]["fde"] >= 0 and json.loads((tmp_path / "run/val.json").read_text())["ade"] > 0
    for name in ("last.pt", "perception.pt", "end_to_end.pt"):
        assert (tmp_path / "run/checkpoints" / name).is_file()
    payload = load_checkpoint(tmp_path / "run/checkpoints/last.pt")
    assert payload["step"] == 4 and payload["stage"] == "end_to_end"
    assert payload["config"] == CONFIG.to_dict()
    model, config = load_model(tmp_path / "run/checkpoints/last.pt")
    assert config == CONFIG and not model.training
    loaded = model.state_dict()
    for name, value in trainer.model.state_dict().items():
        assert torch.equal(loaded[name], value), name


def test_interrupt_and_resume_equals_an_uninterrupted_run(cache: Path, tmp_path: Path) -> None:
    cfg = TRAIN.replace(steps_perception=2, steps_e2e=3, batch_size=3)  # 8 samples: 2 epochs
    reference = make_trainer(cache, tmp_path / "ref", cfg)
    reference.run()

    def stop_at(step: int):
        def hook(trainer: Trainer) -> None:
            if trainer.step == step:
                trainer.request_stop()

        return hook

    run = tmp_path / "run"
    first = make_trainer(cache, run, cfg).run(on_step=stop_at(1))  # inside the perception stage
    assert first == {"step": 1, "interrupted": True, "val": None}
    second = make_trainer(cache, run, cfg, resume=True).run(on_step=stop_at(4))  # inside e2e
    assert second["step"] == 4 and second["interrupted"]
    last = make_trainer(cache, run, cfg, resume=True)
    assert last.stream.position() == {"epoch": 1, "batch": 2}
    assert last.run()["step"] == 5
    ref_state, state = reference.model.state_dict(), last.model.state_dict()
    for name, value in ref_state.items():
        assert torch.equal(state[name], value), name
    ref_opt = reference.stage.optimizer.state_dict()["state"]
    opt = last.stage.optimizer.state_dict()["state"]
    assert all(torch.equal(opt[k]["exp_avg"], ref_opt[k]["exp_avg"]) for k in ref_opt)
    ref_losses = [r["loss"] for r in read_metrics(tmp_path / "ref") if r["kind"] == "train"]
    losses = [r["loss"] for r in read_metrics(run) if r["kind"] == "train"]
    assert losses == ref_losses  # the log has each step exactly once


def test_acceleration_dropout_reaches_the_model_in_training_only(
    cache: Path, tmp_path: Path
) -> None:
    trainer = make_trainer(cache, tmp_path / "run", TRAIN.replace(acceleration_dropout=1.0))
    seen: list[torch.Tensor] = []

    def record(module: torch.nn.Module, _args: tuple, kwargs: dict) -> None:
        if module.training:
            seen.append(kwargs["status"].clone())

    trainer.model.register_forward_pre_hook(record, with_kwargs=True)
    trainer.run()
    assert len(seen) == TRAIN.total_steps
    assert all((s[:, STATUS_ACCELERATION] == 0).all() for s in seen)
    assert all(s[:, :6].abs().sum() > 0 for s in seen)
    train_set = CachedDataset(cache, "train", CONFIG.features)
    assert all(train_set[i]["status"][6:].abs().sum() > 0 for i in range(len(train_set)))


def test_resume_refuses_another_model_config(cache: Path, tmp_path: Path) -> None:
    make_trainer(cache, tmp_path / "run", TRAIN.replace(steps_e2e=0)).run()
    other = CONFIG.replace(name="other")
    train_set = CachedDataset(cache, "train", CONFIG.features)
    with pytest.raises(ValueError, match="config differs"):
        Trainer(other, TRAIN, train_set, tmp_path / "run", init_distributed("cpu"), resume=True)


def test_init_from_fine_tunes_another_runs_weights(cache: Path, tmp_path: Path) -> None:
    make_trainer(cache, tmp_path / "base").run()
    base = load_checkpoint(tmp_path / "base/checkpoints/end_to_end.pt")
    tune = TRAIN.replace(
        steps_perception=0, steps_e2e=1, init_from=str(tmp_path / "base/checkpoints/end_to_end.pt")
    )
    trainer = make_trainer(cache, tmp_path / "tune", tune)
    start = trainer.model.state_dict()
    assert all(torch.equal(start[k], v) for k, v in base["model"].items())
    trainer.run()
    tuned = load_checkpoint(tmp_path / "tune/checkpoints/end_to_end.pt")
    assert tuned["step"] == 1 and tuned["train_config"]["init_from"] == tune.init_from
    assert any(not torch.equal(tuned["model"][k], v) for k, v in base["model"].items())
    train_set = CachedDataset(cache, "train", CONFIG.features)
    with pytest.raises(ValueError, match=r"--init-from .* differs"):
        Trainer(
            CONFIG.replace(name="other"), tune, train_set, tmp_path / "x", init_distributed("cpu")
        )


def test_init_from_a_weights_only_checkpoint_at_a_larger_camera_size_and_other_losses(
    cache: Path, tmp_path: Path
) -> None:
    """The shipped ``bundles/*.pt`` keep only config and weights; the image branch's weights
    fit a larger camera input, so a fine-tune may raise the resolution (and change the losses),
    nothing else."""
    make_trainer(cache, tmp_path / "base", TRAIN.replace(steps_e2e=0)).run()
    full = load_checkpoint(tmp_path / "base/checkpoints/last.pt")
    slim = tmp_path / "slim.pt"
    torch.save({k: full[k] for k in ("config", "model", "seed")}, slim)
    with pytest.raises(CheckpointError, match="lacks"):
        load_checkpoint(slim)
    model, config = load_model(slim)
    assert config == CONFIG and not model.training
    camera = replace(CONFIG.features.camera, width=384, height=96)
    lateral = replace(CONFIG.loss, pose_l1_weights=(1.0, 3.0, 1.0))
    larger = CONFIG.replace(features=replace(CONFIG.features, camera=camera), loss=lateral)
    big_cache = tmp_path / "cache-384"
    write_random_cache(big_cache, "train", larger.features, 4, seed=3)
    tune = TRAIN.replace(steps_perception=0, steps_e2e=1, init_from=str(slim))
    train_set = CachedDataset(big_cache, "train", larger.features)
    trainer = Trainer(larger, tune, train_set, tmp_path / "tune", init_distributed("cpu"))
    start = trainer.model.state_dict()
    assert all(torch.equal(start[k], v) for k, v in full["model"].items())
    trainer.run()
    tuned = load_checkpoint(tmp_path / "tune/checkpoints/end_to_end.pt")
    assert tuned["config"]["features"]["camera"]["width"] == 384
    assert tuned["config"]["loss"]["pose_l1_weights"] == (1.0, 3.0, 1.0)
    wider_net = larger.replace(perception=replace(larger.perception, image_anchors=(4, 16)))
    with pytest.raises(ValueError, match="only the losses, the camera input size and"):
        Trainer(wider_net, tune, train_set, tmp_path / "x", init_distributed("cpu"))


def test_init_from_may_turn_the_ego_acceleration_off(cache: Path, tmp_path: Path) -> None:
    """A planner fine-tuned without the acceleration (``--no-ego-acceleration``) starts from
    one trained with it: the mask is an input, not a parameter; its checkpoint says so."""
    make_trainer(cache, tmp_path / "base", TRAIN.replace(steps_e2e=0)).run()
    blind = CONFIG.replace(planner=replace(CONFIG.planner, ego_acceleration=False))
    tune = TRAIN.replace(
        steps_perception=0, steps_e2e=1, init_from=str(tmp_path / "base/checkpoints/last.pt")
    )
    train_set = CachedDataset(cache, "train", blind.features)
    Trainer(blind, tune, train_set, tmp_path / "tune", init_distributed("cpu")).run()
    model, config = load_model(tmp_path / "tune/checkpoints/end_to_end.pt")
    assert config.planner.ego_acceleration is False
    status = torch.zeros(2, 8)
    status[:, 1], status[:, 4] = 1.0, 4.0
    moving = status.clone()
    moving[:, 6:] = torch.tensor([2.5, -1.0])
    with torch.no_grad():
        assert torch.equal(model.planner.encode_ego(status), model.planner.encode_ego(moving))
    args = train_cli.parser().parse_args(
        ["--data", "d", "--split", "s", "--out", "o", "--config", "demo", "--no-ego-acceleration"]
    )
    assert train_cli.model_config_from_args(args).planner.ego_acceleration is False


def test_checkpoint_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x80\x02 not a checkpoint")
    with pytest.raises(CheckpointError, match=r"bad\.pt is unreadable"):
        load_checkpoint(bad)
    partial = tmp_path / "partial.pt"
    torch.save({"model": {}}, partial)
    with pytest.raises(CheckpointError, match=r"partial\.pt lacks"):
        load_checkpoint(partial)


def test_cli_trains_with_a_dispatch_then_plots(cache: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = ["--data", str(tmp_path), "--cache", str(cache), "--split", "train,extra"]
    args += ["--val-split", "val", "--config", "demo", "--out", str(run), "--no-progress"]
    args += ["--steps-perception", "1", "--steps-e2e", "1", "--batch-size", "2", "--no-val-pdms"]
    assert train_cli.main([*args, "--dispatch", "per-sample", "--seed", "3"]) == 0
    config = ArtemisConfig.load(run / "config.json")
    assert config.planner.dispatch == "per-sample"
    assert load_checkpoint(run / "checkpoints/last.pt")["seed"] == 3
    assert train_cli.main(["plot", str(run)]) == 0
    png = run / "training_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert train_cli.main(["plot", str(tmp_path / "nothing")]) == 2


def test_cli_errors_are_clear(cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["--data", str(tmp_path), "--cache", str(cache), "--split", "train"]
    base += ["--out", str(tmp_path / "run"), "--no-progress"]
    if not torch.cuda.is_available():
        assert train_cli.main([*base, "--device", "cuda"]) == 2
        assert "no CUDA GPU" in capsys.readouterr().err
    assert train_cli.main([*base, "--batch-size", "3", "--grad-accum", "2"]) == 2
    assert "not a multiple" in capsys.readouterr().err
