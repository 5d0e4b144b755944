"""Training hyper-parameters (separate from the model config: they do not change the network).

Paper: AdamW, lr 2e-4, weight decay 1e-4, batch 128 on two GPUs, perception stage then
end-to-end stage. Where the paper is silent:

* **Schedule.** Linear warm-up then cosine decay to ``min_lr_ratio``·lr, restarted for each
  stage (the navsim/DiffusionDrive ``WarmupCosLR`` pattern; each stage is its own training in
  the staged methods the paper cites). ``schedule="constant"`` keeps lr fixed after warm-up.
* **Optimizer per stage.** A fresh AdamW at each stage start, for the same reason.
* **Gradient clipping** at global norm ``grad_clip_norm`` (0 disables): the NLL term of the
  Gaussian head spikes when σ is small early in the end-to-end stage.
* **Ego-acceleration dropout** (``acceleration_dropout``, default off): the probability that a
  training sample's status loses its acceleration (``artemis.model.training.augment``).
* **Ego-status dropout** (``status_dropout``, default off): the probability that a sample's
  status loses its velocity and acceleration (PlanTF's state dropout).
* **Batch size** is global (all ranks and micro-batches together) so a run's optimisation does
  not depend on the number of devices; ``grad_accum`` splits each rank's share further.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

from artemis.core.config import dataclass_from_dict

Schedule = Literal["cosine", "constant"]
Device = Literal["cpu", "cuda"]
STAGES: tuple[str, ...] = ("perception", "end_to_end")


@dataclass(frozen=True)
class TrainConfig:
    steps_perception: int = 2000
    steps_e2e: int = 4000
    batch_size: int = 32
    grad_accum: int = 1
    lr: float = 2e-4
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    schedule: Schedule = "cosine"
    warmup_steps: int = 100
    min_lr_ratio: float = 0.01
    grad_clip_norm: float = 1.0
    seed: int = 0
    deterministic: bool = True
    device: Device = "cpu"
    bf16_autocast: bool = True
    num_workers: int = 0
    val_every: int = 250
    val_max_batches: int = 0
    checkpoint_every: int = 250
    progress: bool = True
    #: Probability per training sample of zeroing the ego acceleration in its status.
    acceleration_dropout: float = 0.0
    #: Probability per training sample of zeroing the ego velocity and acceleration.
    status_dropout: float = 0.0
    #: Fine-tuning: the checkpoint whose weights the run starts from (its stages start afresh).
    init_from: str | None = None

    def __post_init__(self) -> None:
        checks = {
            "steps_perception": self.steps_perception >= 0,
            "steps_e2e": self.steps_e2e >= 0,
            "batch_size": self.batch_size >= 1,
            "grad_accum": self.grad_accum >= 1,
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "warmup_steps": self.warmup_steps >= 0,
            "min_lr_ratio": 0 <= self.min_lr_ratio <= 1,
            "grad_clip_norm": self.grad_clip_norm >= 0,
            "num_workers": self.num_workers >= 0,
            "val_every": self.val_every >= 0,
            "val_max_batches": self.val_max_batches >= 0,
            "checkpoint_every": self.checkpoint_every >= 0,
            "acceleration_dropout": 0.0 <= self.acceleration_dropout <= 1.0,
            "status_dropout": 0.0 <= self.status_dropout <= 1.0,
            "schedule": self.schedule in ("cosine", "constant"),
            "device": self.device in ("cpu", "cuda"),
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"TrainConfig: invalid value for {bad}: {self}")

    def stage_steps(self) -> list[tuple[str, int]]:
        return [("perception", self.steps_perception), ("end_to_end", self.steps_e2e)]

    @property
    def total_steps(self) -> int:
        return self.steps_perception + self.steps_e2e

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        return dataclass_from_dict(cls, data)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self, **changes: Any) -> TrainConfig:
        return replace(self, **changes)
