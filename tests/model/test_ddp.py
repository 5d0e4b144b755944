"""DDP on 2 CPU processes (gloo) equals one process on the same global batch, with an expert
that one rank never routes to and experts no rank routes to."""

from __future__ import annotations

import dataclasses
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from artemis.model.checkpoint import build_model, load_checkpoint, unwrap
from artemis.model.config import ArtemisConfig, demo_config
from artemis.model.data.dataset import CachedDataset, make_loader, split_batch
from artemis.model.data.random_cache import write_random_cache
from artemis.model.training.config import TrainConfig
from artemis.model.training.distributed import init_distributed, shutdown
from artemis.model.training.loop import Trainer, seed_everything

LEFT, RIGHT = 0, 2  # driving-command indices (left, straight, right, unknown)
NUM_SAMPLES = 12
SEED = 11
TRAIN = TrainConfig(
    steps_perception=1,
    steps_e2e=2,
    batch_size=4,
    warmup_steps=0,
    seed=SEED,
    val_every=0,
    checkpoint_every=0,
    progress=False,
)


def ddp_config() -> ArtemisConfig:
    """Demo config without dropout (identical forward passes) and command routing: left goes
    to expert 0 (expert 1 fills the second top-k slot with gate 0), right to expert 2 (expert
    0 second); experts 3 and 4 receive no sample at all."""
    config = demo_config()
    return config.replace(
        perception=dataclasses.replace(config.perception, gpt_dropout=0.0),
        planner=dataclasses.replace(config.planner, routing="command"),
    )


def rank_commands() -> list[int]:
    """Commands per dataset index so that rank 0's shard is all left and rank 1's all right:
    DistributedSampler gives rank r the positions r::2 of the epoch's seeded permutation."""
    perm = torch.randperm(NUM_SAMPLES, generator=torch.Generator().manual_seed(SEED)).tolist()
    commands = [0] * NUM_SAMPLES
    for position, index in enumerate(perm):
        commands[index] = LEFT if position % 2 == 0 else RIGHT
    return commands


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _worker(rank: int, world: int, port: int, cache: str, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    config = ddp_config()
    ctx = init_distributed("cpu")
    try:
        dataset = CachedDataset(cache, "train", config.features)
        trainer = Trainer(config, TRAIN, dataset, Path(out) / "run", ctx)
        trainer.run()
        torch.save(unwrap(trainer.model).state_dict(), Path(out) / f"rank{rank}.pt")
    finally:
        shutdown(ctx)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ddp-cache")
    write_random_cache(root, "train", ddp_config().features, NUM_SAMPLES, 3, rank_commands())
    return root


def test_the_batch_leaves_experts_unused_on_one_rank_or_all(cache: Path) -> None:
    """The forced case really happens: expert 2 only on rank 1, experts 3 and 4 on none."""
    config = ddp_config()
    seed_everything(SEED, True)
    model = build_model(config).eval()
    dataset = CachedDataset(cache, "train", config.features)
    loader, _ = make_loader(dataset, TRAIN.batch_size, seed=SEED)
    used = []
    for shard in split_batch(next(iter(loader)), 2):
        with torch.no_grad():
            out = model(**shard["features"])
        used.append(set(out["topk_indices"].unique().tolist()))
    assert used == [{0, 1}, {0, 2}]


@pytest.mark.timeout(300)
def test_two_gloo_ranks_match_one_process_on_the_global_batch(cache: Path, tmp_path: Path) -> None:
    mp.spawn(_worker, args=(2, free_port(), str(cache), str(tmp_path)), nprocs=2, join=True)
    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    params = dict(build_model(ddp_config()).named_parameters())
    for name in params:
        assert torch.equal(rank0[name], rank1[name]), f"ranks differ on {name}"
    saved = load_checkpoint(tmp_path / "run/checkpoints/last.pt")
    assert saved["step"] == TRAIN.total_steps
    assert not list((tmp_path / "run/checkpoints").glob(".*.tmp"))

    config = ddp_config()
    dataset = CachedDataset(cache, "train", config.features)
    single = Trainer(
        config, TRAIN.replace(grad_accum=2), dataset, tmp_path / "single", init_distributed("cpu")
    )
    seed_everything(SEED, True)
    initial = {n: p.detach().clone() for n, p in build_model(config).named_parameters()}
    single.run()
    reference = dict(single.model.named_parameters())
    for name in params:
        torch.testing.assert_close(rank0[name], reference[name].detach(), rtol=1e-4, atol=2e-5)

    def moved(state: dict[str, torch.Tensor], prefix: str) -> bool:
        return any(not torch.equal(state[n], initial[n]) for n in initial if n.startswith(prefix))

    expert = "planner.moe.private.{}."
    assert moved(rank0, expert.format(2)), "rank 1's expert did not train on rank 0"
    assert not moved(rank0, expert.format(3)) and not moved(rank0, expert.format(4))
    assert moved(rank0, "perception.") and moved(rank0, "planner.moe.shared")
