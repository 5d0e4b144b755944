"""Torch Dataset over the feature cache, its collate function and a resumable DDP sampler."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, DistributedSampler

from artemis.core.config import FeatureConfig
from artemis.model.data.store import (
    FEATURE_KEYS,
    TARGET_KEYS,
    CacheError,
    Manifest,
    cache_dir,
    read_entry,
    validate_entry,
)

Batch = dict[str, Any]


class CachedDataset(Dataset):
    """The cached tokens of one split, in sorted token order, as dicts of tensors.

    ``allow_incomplete`` reads a split whose build was interrupted or had failures (only the
    entries listed as finished); by default such a split is refused so a run never trains on
    a silently partial cache.
    """

    def __init__(
        self,
        cache_root: str | Path,
        split: str,
        config: FeatureConfig,
        allow_incomplete: bool = False,
        validate: bool = True,
    ) -> None:
        self.folder = cache_dir(cache_root, config)
        self.config = config
        self.validate = validate
        manifest = Manifest.load(self.folder)
        if split not in manifest.splits:
            raise CacheError(
                f"cache {self.folder} has no split {split!r} (has {sorted(manifest.splits)}); "
                f"run `artemis cache --split {split}`"
            )
        record = manifest.splits[split]
        if not record.complete and not allow_incomplete:
            raise CacheError(
                f"cache {self.folder} split {split!r} is incomplete "
                f"({len(record.entries)} entries, {len(record.failed)} failed); re-run the build"
            )
        if not record.entries:
            raise CacheError(f"cache {self.folder} split {split!r} has no entries")
        self.split = split
        self.tokens: list[str] = sorted(record.entries)
        self._paths = [self.folder / record.entries[t] for t in self.tokens]

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path = self._paths[index]
        arrays = read_entry(path)
        if self.validate:
            validate_entry(arrays, self.config, str(path))
        sample: dict[str, Any] = {
            k: torch.from_numpy(arrays[k]) for k in (*FEATURE_KEYS, *TARGET_KEYS)
        }
        sample["token"] = self.tokens[index]
        return sample


def split_names(value: str) -> list[str]:
    """The split names of a comma-separated ``--split`` value, each once, in order."""
    names = [name.strip() for name in value.split(",")]
    if not all(names):
        raise ValueError(f"--split {value!r}: empty split name")
    if len(set(names)) != len(names):
        raise ValueError(f"--split {value!r}: a split is named twice")
    return names


def splits_dataset(cache_root: str | Path, splits: Sequence[str], config: FeatureConfig) -> Dataset:
    """The cached tokens of several splits, one after the other (one split: its dataset).

    A token in two of the splits is refused: it would be drawn twice as often as the others.
    """
    parts = [CachedDataset(cache_root, split, config) for split in splits]
    if len(parts) == 1:
        return parts[0]
    seen: dict[str, str] = {}
    for part in parts:
        for token in part.tokens:
            if token in seen:
                raise CacheError(
                    f"token {token} is in both split {seen[token]!r} and {part.split!r}"
                )
            seen[token] = part.split
    return ConcatDataset(parts)


def collate_batch(samples: Sequence[dict[str, Any]]) -> Batch:
    """Stack samples into ``{"features": {...}, "targets": {...}, "tokens": [...]}``."""
    if not samples:
        raise ValueError("collate_batch: empty batch")
    return {
        "features": {k: torch.stack([s[k] for s in samples]) for k in FEATURE_KEYS},
        "targets": {k: torch.stack([s[k] for s in samples]) for k in TARGET_KEYS},
        "tokens": [s["token"] for s in samples],
    }


def split_batch(batch: Batch, parts: int) -> list[Batch]:
    """Strided micro-batches ``batch[j::parts]``: the same partition DDP ranks get of a global
    batch from DistributedSampler, so gradient accumulation over them equals a DDP step."""
    size = len(batch["tokens"])
    if parts < 1 or size % parts:
        raise ValueError(f"cannot split a batch of {size} into {parts} equal micro-batches")
    out = []
    for j in range(parts):
        out.append(
            {
                "features": {k: v[j::parts] for k, v in batch["features"].items()},
                "targets": {k: v[j::parts] for k, v in batch["targets"].items()},
                "tokens": batch["tokens"][j::parts],
            }
        )
    return out


def move_batch(batch: Batch, device: torch.device | str) -> Batch:
    """The batch's tensors on ``device``."""
    return {
        "features": {k: v.to(device, non_blocking=True) for k, v in batch["features"].items()},
        "targets": {k: v.to(device, non_blocking=True) for k, v in batch["targets"].items()},
        "tokens": batch["tokens"],
    }


class ResumableDistributedSampler(DistributedSampler):
    """DistributedSampler whose current epoch can start after ``start`` of this rank's samples.

    The per-epoch order is DistributedSampler's (seeded ``seed + epoch``), so a run resumed at
    (epoch, start) draws exactly the samples the uninterrupted run would have drawn next.
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int, shuffle: bool):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed)
        self.start = 0

    def set_position(self, epoch: int, start: int) -> None:
        if start < 0 or start > self.num_samples:
            raise ValueError(f"sampler start {start} outside [0, {self.num_samples}]")
        self.set_epoch(epoch)
        self.start = start

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.start :])

    def __len__(self) -> int:
        return self.num_samples - self.start


def make_loader(
    dataset: Dataset,
    batch_size: int,
    rank: int = 0,
    world_size: int = 1,
    seed: int = 0,
    shuffle: bool = True,
    num_workers: int = 0,
    drop_last: bool = True,
) -> tuple[DataLoader, ResumableDistributedSampler]:
    """A loader of this rank's shard (``batch_size`` per rank) and its sampler.

    The loader has its own generator: creating an iterator (every epoch, and on resume) then
    leaves the global torch RNG, and with it dropout, untouched, which exact resume needs.
    """
    if batch_size < 1:
        raise ValueError(f"batch size must be >= 1, got {batch_size}")
    sampler = ResumableDistributedSampler(dataset, world_size, rank, seed, shuffle)
    if drop_last and sampler.num_samples < batch_size:
        raise ValueError(
            f"the split has {len(dataset)} samples: {sampler.num_samples} per rank over "
            f"{world_size} rank(s), fewer than one batch of {batch_size}"
        )
    loader = DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate_batch,
        drop_last=drop_last,
        persistent_workers=False,
        generator=torch.Generator().manual_seed(seed),
    )
    return loader, sampler
