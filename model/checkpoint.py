"""Training checkpoints: everything needed to resume, and the resolved config to rebuild the model.

A checkpoint is a ``torch.save`` dict with the keys :data:`REQUIRED_KEYS` (plus optional
``train_config``); a weights-only checkpoint (the shipped ``bundles/*.pt``) keeps only
:data:`WEIGHTS_KEYS` of them and serves to rebuild, evaluate or fine-tune a model, not to
resume. Every value is a tensor or a plain Python container, so it loads with
``torch.load(weights_only=True)``: a checkpoint file cannot run code when opened. Writes are
atomic (temporary file, then rename) so an interrupted save never corrupts the last checkpoint.
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from artemis.model.config import ArtemisConfig

REQUIRED_KEYS: tuple[str, ...] = (
    "config",
    "model",
    "optimizer",
    "scheduler",
    "step",
    "stage",
    "data_position",
    "rng",
    "seed",
)

WEIGHTS_KEYS: tuple[str, ...] = ("config", "model")

FILE_MODE = 0o644


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable or lacks a required entry."""


def unwrap(model: nn.Module) -> nn.Module:
    """The bare model inside a DistributedDataParallel wrapper (or the model itself)."""
    return model.module if hasattr(model, "module") else model


def capture_rng() -> dict[str, Any]:
    """This process's RNG states (torch CPU, CUDA when present, numpy, python) as plain data."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached],
        "python": _to_lists(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    random.setstate(_to_tuples(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _to_lists(value: Any) -> Any:
    return [_to_lists(v) for v in value] if isinstance(value, tuple) else value


def _to_tuples(value: Any) -> Any:
    return tuple(_to_tuples(v) for v in value) if isinstance(value, list) else value


def save_checkpoint(
    path: str | Path,
    *,
    model: nn.Module,
    config: ArtemisConfig,
    optimizer: torch.optim.Optimizer | None,
    scheduler: Any | None,
    step: int,
    stage: str,
    data_position: dict[str, int],
    rng: list[dict[str, Any]],
    seed: int,
    train_config: dict[str, Any] | None = None,
) -> None:
    """Write a checkpoint atomically (``rng``: one state per rank, index = rank)."""
    payload = {
        "config": config.to_dict(),
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "step": int(step),
        "stage": stage,
        "data_position": dict(data_position),
        "rng": rng,
        "seed": int(seed),
        "train_config": train_config,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and check a training checkpoint (resumable); errors name the file and what is wrong."""
    return _read(path, map_location, REQUIRED_KEYS)


def load_weights(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a training or a weights-only checkpoint: at least its config and state dict."""
    return _read(path, map_location, WEIGHTS_KEYS)


def _read(
    path: str | Path, map_location: str | torch.device, required: tuple[str, ...]
) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is unreadable or truncated ({exc})") from exc
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path} is not a checkpoint dict")
    missing = [k for k in required if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {missing}")
    return payload


def build_model(config: ArtemisConfig) -> nn.Module:
    """The ARTEMIS network of ``config`` (freshly initialised)."""
    from artemis.model.artemis_model import ArtemisModel

    return ArtemisModel(config)


def load_model(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[nn.Module, ArtemisConfig]:
    """Rebuild the model from the checkpoint's stored config and load its weights (eval mode);
    a weights-only checkpoint will do."""
    payload = load_weights(path, map_location)
    config = ArtemisConfig.from_dict(payload["config"])
    model = build_model(config)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as exc:
        raise CheckpointError(f"checkpoint {path}: weights do not fit its config ({exc})") from exc
    return model.eval(), config
