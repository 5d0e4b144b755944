"""Feature cache format, Dataset/collate, DDP sharding and resumable sampling."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from artemis.core.config import FeatureConfig
from artemis.model.config import demo_config
from artemis.model.data import cache_cli
from artemis.model.data.cache import CacheBuildConfig, build_cache, compute_entry
from artemis.model.data.dataset import (
    CachedDataset,
    ResumableDistributedSampler,
    collate_batch,
    make_loader,
    split_batch,
    split_names,
    splits_dataset,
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


def test_several_splits_train_as_their_union(tmp_path: Path) -> None:
    write_random_cache(tmp_path, "train", CFG, 3, seed=1)
    write_random_cache(tmp_path, "train-large", CFG, 4, seed=2, token_prefix="large")
    assert split_names(" train, train-large") == ["train", "train-large"]
    for bad, message in (("train,,val", "empty split"), ("train,train", "named twice")):
        with pytest.raises(ValueError, match=message):
            split_names(bad)
    assert isinstance(splits_dataset(tmp_path, ["train"], CFG), CachedDataset)
    union = splits_dataset(tmp_path, ["train", "train-large"], CFG)
    tokens = [union[i]["token"] for i in range(len(union))]
    assert tokens == [f"tok-{i:05d}" for i in range(3)] + [f"large-{i:05d}" for i in range(4)]
    write_random_cache(tmp_path, "val", CFG, 2, seed=3)
    with pytest.raises(CacheError, match="tok-00000 is in both split 'train' and 'val'"):
        splits_dataset(tmp_path, ["train", "val"], CFG)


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


def _with_sensors(fixture: Path, dest: Path) -> Path:
    """A copy of navsim-micro plus small camera JPEGs and LiDAR PCDs at every cached frame."""
    from PIL import Image

    from artemis.world.navsim.pcd import write_pcd
    from artemis.world.navsim.scene import SceneFilter, SceneLoader

    shutil.copytree(fixture, dest)
    loader = SceneLoader(dest, "mini", SceneFilter(**CacheBuildConfig().scene_filter_kwargs()))
    rng = np.random.default_rng(0)
    for token in loader.tokens:
        scene = loader.get_scene(token)
        i = scene.current_index
        for name in CFG.camera.cameras:
            path = scene.camera_path(i, name)
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(rng.integers(0, 255, (108, 192, 3), dtype=np.uint8)).save(path)
        points = rng.uniform(-30, 30, (6, 500)).astype(np.float32)
        scene.lidar_path(i).parent.mkdir(parents=True, exist_ok=True)
        write_pcd(scene.lidar_path(i), points)
    return dest


def test_build_is_parallel_resumable_and_matches_the_feature_code(
    navsim_micro: Path, tmp_path: Path
) -> None:
    from artemis.world.navsim.scene import SceneFilter, SceneLoader

    data = _with_sensors(navsim_micro, tmp_path / "data")
    out = tmp_path / "cache"
    first = build_cache(data, "mini", CFG, out, CacheBuildConfig(workers=2, progress=False))
    assert first.ok and first.written == first.total >= 2 and first.skipped == 0
    ds = CachedDataset(out, "mini", CFG)
    assert len(ds) == first.total
    loader = SceneLoader(data, "mini", SceneFilter(**CacheBuildConfig().scene_filter_kwargs()))
    expected = compute_entry(loader.get_scene(ds.tokens[0]), CFG)
    for key, value in expected.items():
        np.testing.assert_array_equal(ds[0][key].numpy(), value)

    (first.folder / Manifest.load(first.folder).splits["mini"].entries[ds.tokens[0]]).unlink()
    again = build_cache(data, "mini", CFG, out, CacheBuildConfig(workers=1, progress=False))
    assert (again.written, again.skipped) == (1, first.total - 1)
    assert len(CachedDataset(out, "mini", CFG)) == first.total


def test_failed_scenes_are_named_and_leave_the_split_incomplete(
    navsim_micro: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    args = ["--data", str(navsim_micro), "--split", "mini", "--config", "demo"]
    args += ["--out", str(tmp_path), "--workers", "1", "--no-progress"]
    assert cache_cli.main(args) == 1
    err = capsys.readouterr().err
    assert "CAM_L0" in err and "image not found" in err
    with pytest.raises(CacheError, match="incomplete"):
        CachedDataset(tmp_path, "mini", CFG)
    assert cache_cli.main([*args[:-3], "--workers", "0"]) == 2
