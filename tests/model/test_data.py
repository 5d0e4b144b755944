"""Feature cache format, Dataset/collate, DDP sharding and resumable sampling."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from artemis.core.config import FeatureConfig
from artemis.model.config import demo_config
from artemis.model.data.dataset import (
    CachedDataset,
    ResumableDistributedSampler,
    collate_batch,
    make_loader,
    split_batch,
)
from artemis.model.data.random_cache import random_entry, write_random_cache
from artemis.model.data.store import (
    CacheError,
    Manifest,
    cache_dir,
    expected_shapes,
    feature_config_key,
    read_entry,
    validate_entry,
    write_entry,
)

CFG: FeatureConfig = demo_config().features


def test_key_is_stable_and_tracks_every_field() -> None:
    assert feature_config_key(CFG) == feature_config_key(FeatureConfig.from_dict(CFG.to_dict()))
    other = dataclasses.replace(CFG, lidar=dataclasses.replace(CFG.lidar, split_height=0.3))
    assert feature_config_key(other) != feature_config_key(CFG)
    assert cache_dir("root", CFG).name == feature_config_key(CFG)


def test_entry_round_trip_is_atomic_and_typed(tmp_path: Path) -> None:
    entry = random_entry(CFG, np.random.default_rng(0), command=2)
    path = tmp_path / "split" / "log" / "tok.npz"
    write_entry(path, entry)
    assert [p.name for p in path.parent.iterdir()] == ["tok.npz"]  # no temporary left behind
    back = read_entry(path)
    for key, value in entry.items():
        np.testing.assert_array_equal(back[key], value)
    assert back["agent_labels"].dtype == np.bool_ and back["bev_semantic_map"].dtype == np.int64
    validate_entry(back, CFG, "x")


def test_truncated_or_missing_entry_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "a.npz"
    write_entry(path, random_entry(CFG, np.random.default_rng(0), 0))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CacheError, match=r"a\.npz.*(corrupt|truncated)"):
        read_entry(path)
    with pytest.raises(CacheError, match=r"b\.npz is missing"):
        read_entry(tmp_path / "b.npz")


def test_validate_entry_reports_the_wrong_shape() -> None:
    entry = random_entry(CFG, np.random.default_rng(0), 0)
    entry["lidar"] = entry["lidar"][:, :-1]
    with pytest.raises(CacheError, match="lidar has shape"):
        validate_entry(entry, CFG, "tok")
    with pytest.raises(CacheError, match="missing"):
        validate_entry({"camera": entry["camera"]}, CFG, "tok")


def test_dataset_items_and_collate(tmp_path: Path) -> None:
    write_random_cache(tmp_path, "train", CFG, 6, seed=1, commands=[0, 1, 2, 3, 0, 1])
    ds = CachedDataset(tmp_path, "train", CFG)
    assert len(ds) == 6 and ds.tokens == sorted(ds.tokens)
    item = ds[2]
    shapes = expected_shapes(CFG)
    for key, shape in shapes.items():
        assert tuple(item[key].shape) == shape, key
    assert item["status"][2] == 1.0  # command "right" one-hot
    batch = collate_batch([ds[i] for i in range(4)])
    assert batch["tokens"] == ds.tokens[:4]
    assert tuple(batch["features"]["camera"].shape) == (4, *shapes["camera"])
    assert batch["targets"]["agent_labels"].dtype == torch.bool
    assert batch["targets"]["bev_semantic_map"].dtype == torch.int64


def test_dataset_refuses_missing_split_and_incomplete_build(tmp_path: Path) -> None:
    folder = write_random_cache(tmp_path, "train", CFG, 2)
    with pytest.raises(CacheError, match="no split 'val'"):
        CachedDataset(tmp_path, "val", CFG)
    manifest = Manifest.load(folder)
    manifest.splits["train"].complete = False
    manifest.save(folder)
    with pytest.raises(CacheError, match="incomplete"):
        CachedDataset(tmp_path, "train", CFG)
    assert len(CachedDataset(tmp_path, "train", CFG, allow_incomplete=True)) == 2
    other = dataclasses.replace(CFG, camera=dataclasses.replace(CFG.camera, width=128))
    with pytest.raises(CacheError, match="no cache manifest"):
        CachedDataset(tmp_path, "train", other)


def test_manifest_with_another_format_is_refused(tmp_path: Path) -> None:
    folder = write_random_cache(tmp_path, "train", CFG, 1)
    raw = json.loads((folder / "manifest.json").read_text())
    raw["format_version"] = 999
    (folder / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(CacheError, match="format 999"):
        Manifest.load(folder)


def test_ranks_get_disjoint_shards_covering_the_split() -> None:
    data = list(range(10))
    shards = [list(ResumableDistributedSampler(data, 2, r, seed=3, shuffle=True)) for r in (0, 1)]
    assert not set(shards[0]) & set(shards[1])
    assert set(shards[0]) | set(shards[1]) == set(data)
    again = list(ResumableDistributedSampler(data, 2, 0, seed=3, shuffle=True))
    assert again == shards[0]


def test_sampler_resumes_mid_epoch_with_the_same_order() -> None:
    data = list(range(12))
    full = ResumableDistributedSampler(data, 1, 0, seed=5, shuffle=True)
    full.set_epoch(2)
    order = list(full)
    resumed = ResumableDistributedSampler(data, 1, 0, seed=5, shuffle=True)
    resumed.set_position(epoch=2, start=5)
    assert list(resumed) == order[5:] and len(resumed) == 7
    with pytest.raises(ValueError, match="outside"):
        resumed.set_position(0, 13)


def test_micro_batches_are_the_ddp_shards_of_a_global_batch(tmp_path: Path) -> None:
    """split_batch(global, 2)[r] holds what DistributedSampler rank r gets of that batch."""
    write_random_cache(tmp_path, "train", CFG, 8)
    ds = CachedDataset(tmp_path, "train", CFG)
    single, _ = make_loader(ds, 4, rank=0, world_size=1, seed=7)
    global_batch = next(iter(single))
    micro = split_batch(global_batch, 2)
    for rank in (0, 1):
        loader, _ = make_loader(ds, 2, rank=rank, world_size=2, seed=7)
        shard = next(iter(loader))
        assert shard["tokens"] == micro[rank]["tokens"]
        assert torch.equal(shard["features"]["lidar"], micro[rank]["features"]["lidar"])
    with pytest.raises(ValueError, match="cannot split"):
        split_batch(global_batch, 3)


def test_loader_refuses_a_split_smaller_than_a_batch(tmp_path: Path) -> None:
    write_random_cache(tmp_path, "train", CFG, 3)
    with pytest.raises(ValueError, match="fewer than one batch"):
        make_loader(CachedDataset(tmp_path, "train", CFG), 3, rank=0, world_size=2)
