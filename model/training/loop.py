"""The training loop: two stages, DDP, gradient accumulation, validation, checkpoints, resume.

One optimizer step consumes one global batch of ``TrainConfig.batch_size`` samples: each of
the ``world_size`` ranks gets its DistributedSampler share and splits it into ``grad_accum``
strided micro-batches. Stop requests (SIGINT/SIGTERM or :meth:`Trainer.request_stop`) are
honoured at a step boundary on every rank at once, after which ``last.pt`` is written, so a
resumed run continues exactly where the interrupted one stopped (same weights, optimizer and
scheduler state, data position and RNG state).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from artemis.model.checkpoint import (
    build_model,
    capture_rng,
    load_checkpoint,
    load_weights,
    restore_rng,
    save_checkpoint,
    unwrap,
)
from artemis.model.config import ArtemisConfig, same_architecture
from artemis.model.data.dataset import Batch, make_loader, move_batch, split_batch
from artemis.model.training.augment import (
    drop_ego_acceleration,
    drop_ego_status,
    step_generator,
)
from artemis.model.training.config import STAGES, TrainConfig
from artemis.model.training.distributed import DistContext, gather_objects, mean_over_ranks
from artemis.model.training.metrics import MetricsLog
from artemis.model.training.schedule import build_optimizer, build_scheduler
from artemis.model.training.validation import ValidationHook, validate

LAST = "last.pt"
RUNNING_LOSS_DECAY = 0.9


def seed_everything(seed: int, deterministic: bool) -> None:
    """Seed torch, numpy and python; ask torch for deterministic kernels where it has them."""
    import random

    import numpy as np

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False


def load_initial_weights(model: nn.Module, config: ArtemisConfig, path: str | Path) -> None:
    """Start from another run's weights (fine-tuning), a training or a weights-only checkpoint;
    its optimizer, schedule and data position are not taken: this run's stages start afresh.

    The model configs must match except for the losses, the camera input size and the ego
    acceleration mask: the image branch is convolutional and pools to fixed anchors, so the
    same weights fit a larger input (fine-tuning at a higher resolution than the first training
    is the FixRes recipe), and the mask changes an input, not a parameter.
    """
    payload = load_weights(path)
    if not same_architecture(ArtemisConfig.from_dict(payload["config"]), config):
        raise ValueError(
            f"--init-from {path}: its model config differs from this run's --config; "
            "fine-tuning needs the same architecture (only the losses, the camera input "
            "size and planner.ego_acceleration may change)"
        )
    model.load_state_dict(payload["model"])


class DataStream:
    """Endless batches of this rank's shard, epoch after epoch, with a resumable position."""

    def __init__(
        self, dataset: Any, batch_size: int, ctx: DistContext, train_config: TrainConfig
    ) -> None:
        self.batch_size = batch_size
        self.loader, self.sampler = make_loader(
            dataset,
            batch_size,
            ctx.rank,
            ctx.world_size,
            train_config.seed,
            True,
            train_config.num_workers,
        )
        self.epoch, self.batch = 0, 0
        self._iter: Iterator[Batch] | None = None

    def seek(self, epoch: int, batch: int) -> None:
        self.epoch, self.batch = epoch, batch
        self._iter = None

    def position(self) -> dict[str, int]:
        return {"epoch": self.epoch, "batch": self.batch}

    def next(self) -> Batch:
        for _ in range(2):
            if self._iter is None:
                self.sampler.set_position(self.epoch, self.batch * self.batch_size)
                self._iter = iter(self.loader)
            try:
                batch = next(self._iter)
            except StopIteration:
                self.epoch, self.batch, self._iter = self.epoch + 1, 0, None
                continue
            self.batch += 1
            return batch
        raise RuntimeError("the training split yields no full batch")


@dataclass
class StageState:
    name: str
    start: int
    steps: int
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler

    @property
    def end(self) -> int:
        return self.start + self.steps


class Trainer:
    """Trains ``config`` on ``train_set`` into ``run_dir`` (see the module docstring)."""

    def __init__(
        self,
        config: ArtemisConfig,
        train_config: TrainConfig,
        train_set: Any,
        run_dir: str | Path,
        ctx: DistContext,
        val_set: Any | None = None,
        resume: bool = False,
        hooks: Iterable[ValidationHook] = (),
    ) -> None:
        self.config, self.train_config, self.ctx = config, train_config, ctx
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.hooks = list(hooks)
        per_rank, rem = divmod(train_config.batch_size, ctx.world_size * train_config.grad_accum)
        if rem or per_rank == 0:
            raise ValueError(
                f"batch size {train_config.batch_size} is not a multiple of world size {ctx.world_size} "
                f"x grad_accum {train_config.grad_accum}"
            )
        seed_everything(train_config.seed, train_config.deterministic)
        model = build_model(config).to(ctx.device)
        if train_config.init_from is not None and not resume:
            load_initial_weights(model, config, train_config.init_from)
        model.train()
        self.model: nn.Module = model
        if ctx.distributed:
            self.model = DistributedDataParallel(
                model,
                device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
                find_unused_parameters=True,
            )
        from artemis.model.losses import ArtemisLoss

        self.losses = {name: ArtemisLoss(config.loss, stage=name) for name in STAGES}
        self.stream = DataStream(
            train_set, train_config.batch_size // ctx.world_size, ctx, train_config
        )
        self.val_loader = None
        if val_set is not None and ctx.is_main:
            val_batch = max(1, min(len(val_set), train_config.batch_size // ctx.world_size))
            self.val_loader, _ = make_loader(
                val_set,
                val_batch,
                shuffle=False,
                drop_last=False,
                num_workers=train_config.num_workers,
            )
        self.metrics = MetricsLog(self.run_dir) if ctx.is_main else None
        self.step = 0
        self.stage: StageState | None = None
        self._stop_requested = False
        self._running: dict[str, float] = {}
        if resume:
            self._resume()
        else:
            torch.manual_seed(train_config.seed + 1 + ctx.rank)
        if ctx.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            config.save(self.run_dir / "config.json")
            (self.run_dir / "train_config.json").write_text(
                json.dumps(train_config.to_dict(), indent=2) + "\n"
            )

    def autocast(self) -> Any:
        if self.ctx.device.type == "cuda" and self.train_config.bf16_autocast:
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return nullcontext()

    def request_stop(self) -> None:
        """Stop at the end of the current step (after writing ``last.pt``)."""
        self._stop_requested = True

    def _stage_for(self, step: int) -> tuple[str, int, int]:
        start = 0
        for name, steps in self.train_config.stage_steps():
            if step < start + steps:
                return name, start, steps
            start += steps
        raise IndexError(f"step {step} is past the last stage")

    def _enter_stage(self, step: int) -> StageState:
        name, start, steps = self._stage_for(step)
        optimizer = build_optimizer(self.model, self.train_config)
        self.stage = StageState(
            name, start, steps, optimizer, build_scheduler(optimizer, steps, self.train_config)
        )
        return self.stage

    def _resume(self) -> None:
        path = self.ckpt_dir / LAST
        payload = load_checkpoint(path, self.ctx.device)
        if payload["config"] != self.config.to_dict():
            raise ValueError(f"{path}: its model config differs from this run's; use a new --out")
        unwrap(self.model).load_state_dict(payload["model"])
        self.step = payload["step"]
        if self.step < self.train_config.total_steps:
            stage = self._enter_stage(self.step)
            if payload["stage"] == stage.name and payload["optimizer"] is not None:
                stage.optimizer.load_state_dict(payload["optimizer"])
                stage.scheduler.load_state_dict(payload["scheduler"])
        self.stream.seek(payload["data_position"]["epoch"], payload["data_position"]["batch"])
        rng = payload["rng"]
        if self.ctx.rank < len(rng):
            restore_rng(rng[self.ctx.rank])
        else:
            torch.manual_seed(self.train_config.seed + 1 + self.ctx.rank + self.step)
        if self.metrics is not None:
            self.metrics.truncate_after(self.step)

    def save(self, name: str = LAST) -> None:
        """Checkpoint the state after ``self.step`` steps (collective; rank 0 writes)."""
        rng = gather_objects(capture_rng(), self.ctx)
        if self.ctx.is_main:
            stage = self.stage
            save_checkpoint(
                self.ckpt_dir / name,
                model=self.model,
                config=self.config,
                optimizer=stage.optimizer if stage else None,
                scheduler=stage.scheduler if stage else None,
                step=self.step,
                stage=stage.name if stage else STAGES[-1],
                data_position=self.stream.position(),
                rng=rng,
                seed=self.train_config.seed,
                train_config=self.train_config.to_dict(),
            )
        if self.ctx.distributed:
            dist.barrier()

    def train_step(self, batch: Batch, stage: StageState) -> dict[str, float]:
        """One optimizer step over this rank's share of a global batch."""
        optimizer = stage.optimizer
        optimizer.zero_grad(set_to_none=True)
        batch = self._augment(batch)
        micro = split_batch(batch, self.train_config.grad_accum)
        sums: dict[str, float] = {}
        for j, part in enumerate(micro):
            part = move_batch(part, self.ctx.device)
            last = j == len(micro) - 1
            sync = nullcontext() if last or not self.ctx.distributed else self.model.no_sync()
            with sync:
                with self.autocast():
                    preds = self.model(**part["features"])
                    total, components = self.losses[stage.name](preds, part["targets"])
                if not torch.isfinite(total):
                    raise FloatingPointError(
                        f"non-finite {stage.name} loss at step {self.step + 1}: {components}"
                    )
                (total / len(micro)).backward()
            sums["loss"] = sums.get("loss", 0.0) + float(total.detach()) / len(micro)
            for key, value in components.items():
                if key == "total":
                    continue
                name = f"loss/{key}"
                sums[name] = sums.get(name, 0.0) + float(value) / len(micro)
        sums["lr"] = optimizer.param_groups[0]["lr"]
        if self.train_config.grad_clip_norm > 0:
            norm = torch.nn.utils.clip_grad_norm_(
                self.model.parameters(), self.train_config.grad_clip_norm
            )
            sums["grad_norm"] = float(norm)
        optimizer.step()
        stage.scheduler.step()
        return sums

    def _augment(self, batch: Batch) -> Batch:
        """The training-only input augmentation of one batch (see ``augment``)."""
        config = self.train_config
        if config.acceleration_dropout == 0.0 and config.status_dropout == 0.0:
            return batch
        generator = step_generator(config.seed, self.step, self.ctx.rank)
        status = drop_ego_acceleration(
            batch["features"]["status"], config.acceleration_dropout, generator
        )
        status = drop_ego_status(status, config.status_dropout, generator)
        return {**batch, "features": {**batch["features"], "status": status}}

    def _should_stop(self) -> bool:
        flag = torch.tensor([float(self._stop_requested)], device=self.ctx.device)
        if self.ctx.distributed:
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item())

    def run_validation(self) -> dict[str, float] | None:
        if not self.ctx.is_main or self.val_loader is None:
            return None
        metrics = validate(
            unwrap(self.model),
            self.val_loader,
            self.ctx.device,
            self.autocast,
            self.train_config.val_max_batches,
            self.hooks,
        )
        stage = self.stage.name if self.stage else STAGES[-1]
        if self.metrics is not None:
            self.metrics.write({"kind": "val", "step": self.step, "stage": stage, **metrics})
        return metrics

    def run(self, on_step: Callable[[Trainer], None] | None = None) -> dict[str, Any]:
        """Train until the last step or a stop request; returns a summary."""
        total = self.train_config.total_steps
        bar = self._progress_bar(total)
        last_val: dict[str, float] | None = None
        interrupted = False
        try:
            while self.step < total:
                if self.stage is None or self.step >= self.stage.end:
                    self._enter_stage(self.step)
                stage = self.stage
                assert stage is not None
                tic = time.perf_counter()
                losses = self.train_step(self.stream.next(), stage)
                self.step += 1
                elapsed = time.perf_counter() - tic
                self._log_step(stage, losses, elapsed, bar)
                if on_step is not None:
                    on_step(self)
                stage_done = self.step == stage.end
                every = self.train_config.val_every
                if stage_done or (every and self.step % every == 0):
                    last_val = self.run_validation() or last_val
                ck_every = self.train_config.checkpoint_every
                if stage_done or (ck_every and self.step % ck_every == 0):
                    self.save()
                if stage_done:
                    self.save(f"{stage.name}.pt")
                if self._should_stop():
                    if not (stage_done or (ck_every and self.step % ck_every == 0)):
                        self.save()
                    interrupted = self.step < total
                    break
        finally:
            if bar is not None:
                bar.close()
        if self.ctx.is_main and not interrupted and last_val is not None:
            (self.run_dir / "val.json").write_text(json.dumps(last_val, indent=2) + "\n")
        return {"step": self.step, "interrupted": interrupted, "val": last_val}

    def _progress_bar(self, total: int) -> Any:
        if not (self.ctx.is_main and self.train_config.progress):
            return None
        from tqdm import tqdm

        return tqdm(total=total, initial=self.step, desc="train", unit="step", dynamic_ncols=True)

    def _log_step(
        self, stage: StageState, losses: dict[str, float], elapsed: float, bar: Any
    ) -> None:
        losses = mean_over_ranks(losses, self.ctx)
        for key, value in losses.items():
            old = self._running.get(key, value)
            self._running[key] = RUNNING_LOSS_DECAY * old + (1 - RUNNING_LOSS_DECAY) * value
        if self.metrics is not None:
            record = {
                "kind": "train",
                "step": self.step,
                "stage": stage.name,
                "samples_per_s": self.train_config.batch_size / max(elapsed, 1e-9),
                "time": time.time(),
                **losses,
            }
            self.metrics.write(record)
        if bar is not None:
            bar.update(1)
            shown = {
                k.removeprefix("loss/"): f"{v:.3g}"
                for k, v in self._running.items()
                if k.startswith("loss")
            }
            bar.set_postfix(stage=stage.name, **shown)
