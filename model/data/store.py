"""On-disk format of the feature cache: key, layout, atomic entry files and the manifest.

Layout under a cache root::

    ROOT/<key>/manifest.json                  what is cached, per split
    ROOT/<key>/<split>/<log>/<token>.npz      one compressed entry per token

``<key>`` is a hash of the :class:`FeatureConfig` (and of this format's version), so caches of
different feature configs live side by side and a config change never reads stale features.
Entries are written to a temporary file and renamed, so a killed build never leaves a partial
entry behind; an existing entry file is therefore complete, which is what makes builds resumable.
This module is torch-free so cache workers never import torch.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from artemis.core.config import FeatureConfig

CACHE_FORMAT_VERSION = 1
FEATURE_KEYS: tuple[str, ...] = ("camera", "lidar", "status")
TARGET_KEYS: tuple[str, ...] = ("trajectory", "agent_states", "agent_labels", "bev_semantic_map")
ENTRY_KEYS: tuple[str, ...] = FEATURE_KEYS + TARGET_KEYS
ENTRY_DTYPES: dict[str, type] = {
    "camera": np.float32,
    "lidar": np.float32,
    "status": np.float32,
    "trajectory": np.float32,
    "agent_states": np.float32,
    "agent_labels": np.bool_,
    "bev_semantic_map": np.int64,
}
MANIFEST_NAME = "manifest.json"


class CacheError(RuntimeError):
    """A cache file or manifest is missing, corrupt or does not match the requested config."""


def feature_config_key(config: FeatureConfig) -> str:
    """Stable 16-hex-digit key of a feature config (sorted JSON, sha256)."""
    payload = json.dumps(
        {"format": CACHE_FORMAT_VERSION, "features": config.to_dict()}, sort_keys=True
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def cache_dir(root: str | Path, config: FeatureConfig) -> Path:
    """The folder holding the cache of ``config`` under ``root``."""
    return Path(root) / feature_config_key(config)


def entry_relpath(split: str, log_name: str, token: str) -> str:
    """Path of one entry relative to the cache folder."""
    for what, value in (("split", split), ("log name", log_name), ("token", token)):
        if not value or "/" in value or value in {".", ".."}:
            raise CacheError(f"invalid {what} {value!r} for a cache entry path")
    return f"{split}/{log_name}/{token}.npz"


def expected_shapes(config: FeatureConfig) -> dict[str, tuple[int, ...]]:
    """Shape of every entry array for ``config`` (the contract of artemis.core.features/targets)."""
    cam, lid, tgt = config.camera, config.lidar, config.target
    return {
        "camera": (3, cam.height, cam.width),
        "lidar": (lid.channels, lid.height, lid.width),
        "status": (8,),
        "trajectory": (config.trajectory.num_poses, 3),
        "agent_states": (tgt.num_agents, 5),
        "agent_labels": (tgt.num_agents,),
        "bev_semantic_map": (tgt.bev_height, tgt.bev_width),
    }


def validate_entry(arrays: Mapping[str, np.ndarray], config: FeatureConfig, where: str) -> None:
    """Raise :class:`CacheError` naming ``where`` if keys or shapes differ from ``config``'s."""
    missing = [k for k in ENTRY_KEYS if k not in arrays]
    if missing:
        raise CacheError(f"{where}: missing array(s) {missing}")
    for key, shape in expected_shapes(config).items():
        got = tuple(np.shape(arrays[key]))
        if got != shape:
            raise CacheError(f"{where}: {key} has shape {got}, expected {shape}")


def write_entry(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write one entry as compressed npz, atomically (temporary file in the same folder, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    missing = [k for k in ENTRY_KEYS if k not in arrays]
    if missing:
        raise CacheError(f"entry {path}: missing array(s) {missing}")
    data = {k: np.ascontiguousarray(arrays[k], dtype=ENTRY_DTYPES[k]) for k in ENTRY_KEYS}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            np.savez_compressed(handle, **data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_entry(path: str | Path) -> dict[str, np.ndarray]:
    """Read one entry; a missing, truncated or foreign file raises :class:`CacheError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise CacheError(f"cache entry {path} is missing")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise CacheError(f"cache entry {path} is corrupt or truncated ({exc})") from exc
    missing = [k for k in ENTRY_KEYS if k not in arrays]
    if missing:
        raise CacheError(f"cache entry {path}: missing array(s) {missing}")
    return arrays


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class SplitRecord:
    """What is cached of one split: the source, the scene filter and token -> entry path."""

    data_root: str
    scene_filter: dict[str, Any]
    entries: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    failed: dict[str, str] = field(default_factory=dict)


@dataclass
class Manifest:
    """The cache folder's index (``manifest.json``)."""

    key: str
    feature_config: dict[str, Any]
    format_version: int = CACHE_FORMAT_VERSION
    splits: dict[str, SplitRecord] = field(default_factory=dict)

    @classmethod
    def create(cls, config: FeatureConfig) -> Manifest:
        return cls(key=feature_config_key(config), feature_config=config.to_dict())

    @classmethod
    def load(cls, folder: str | Path) -> Manifest:
        path = Path(folder) / MANIFEST_NAME
        if not path.is_file():
            raise CacheError(f"no cache manifest at {path}; build the cache with `artemis cache`")
        try:
            raw = json.loads(path.read_text())
            splits = {name: SplitRecord(**rec) for name, rec in raw.pop("splits").items()}
            manifest = cls(**raw, splits=splits)
        except (json.JSONDecodeError, TypeError, KeyError) as exc:
            raise CacheError(f"cache manifest {path} is malformed ({exc})") from exc
        if manifest.format_version != CACHE_FORMAT_VERSION:
            raise CacheError(
                f"cache manifest {path} has format {manifest.format_version}, "
                f"this code reads format {CACHE_FORMAT_VERSION}; rebuild the cache"
            )
        return manifest

    def save(self, folder: str | Path) -> None:
        raw = {
            "key": self.key,
            "format_version": self.format_version,
            "feature_config": self.feature_config,
            "splits": {name: vars(rec) for name, rec in self.splits.items()},
        }
        atomic_write_text(Path(folder) / MANIFEST_NAME, json.dumps(raw, indent=1) + "\n")
