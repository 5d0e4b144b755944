"""``artemis forward``: one PyTorch forward pass of a config on a random scene, with random
weights: parameter counts, CPU time, the plan and routing it produces.

The weights are freshly initialised from ``--seed``: this shows the network's interfaces and
sizes (``--config paper`` for the paper's), not a driving policy; ``artemis demo`` plans a real
scene with the trained demo bundle.
"""

from __future__ import annotations

import argparse
import time

import torch

from artemis.core.config import DRIVING_COMMANDS, STATUS_DIM
from artemis.model.artemis_model import ArtemisModel, parameter_counts
from artemis.model.config import ArtemisConfig, resolve_config

DEMO_SPEED_RANGE_MPS = (2.0, 12.0)


def random_scene(
    config: ArtemisConfig, command: str, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """camera [1,3,H,W] in [0,1], LiDAR histogram [1,C,Hl,Wl], status [1,8] for ``command``."""
    camera_cfg, lidar_cfg = config.features.camera, config.features.lidar
    camera = torch.rand(1, 3, camera_cfg.height, camera_cfg.width, generator=generator)
    lidar = torch.rand(
        1, lidar_cfg.channels, lidar_cfg.height, lidar_cfg.width, generator=generator
    )
    status = torch.zeros(1, STATUS_DIM)
    status[0, DRIVING_COMMANDS.index(command)] = 1.0
    low, high = DEMO_SPEED_RANGE_MPS
    status[0, 4] = low + (high - low) * torch.rand(1, generator=generator).item()
    status[0, 6:] = torch.randn(2, generator=generator) * 0.5
    return camera, lidar, status


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="artemis forward", description=__doc__)
    parser.add_argument("--config", default="demo", help="demo | paper | path to a JSON config")
    parser.add_argument("--seed", type=int, default=0, help="seed of weights, scene and noise")
    parser.add_argument("--command", default="straight", choices=DRIVING_COMMANDS)
    parser.add_argument(
        "--sample", action="store_true", help="sample each waypoint (seeded) instead of the mean"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        config = resolve_config(args.config)
    except (FileNotFoundError, ValueError) as exc:
        print(f"artemis forward: {exc}")
        return 2
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model = ArtemisModel(config).eval()
    generator = torch.Generator().manual_seed(args.seed)
    camera, lidar, status = random_scene(config, args.command, generator)
    steps = config.planner.num_steps
    noise = torch.randn(1, steps, 3, generator=generator) if args.sample else None
    start = time.perf_counter()
    with torch.no_grad():
        out = model.propose(camera, lidar, status, noise=noise)
    elapsed_ms = 1000.0 * (time.perf_counter() - start)
    counts = parameter_counts(model)
    interval = config.features.trajectory.interval_s
    print(
        f"ARTEMIS forward pass (random weights): config {config.name!r}, seed {args.seed}, command {args.command!r}"
    )
    print(
        f"parameters: {counts.total / 1e6:.2f}M total, {counts.active / 1e6:.2f}M active "
        f"per step ({counts.per_expert / 1e6:.2f}M per expert)"
    )
    print(f"forward + {model.num_experts} expert proposals: {elapsed_ms:.0f} ms on CPU")
    print("\nplan (ego frame):   t [s]     x [m]     y [m]  heading   sigma(x, y, heading)")
    for t in range(steps):
        x, y, h = out["trajectory"][0, t].tolist()
        sx, sy, sh = out["sigma"][0, t].tolist()
        print(
            f"  {(t + 1) * interval:17.1f} {x:9.2f} {y:9.2f} {h:8.3f}   "
            f"({sx:.2f}, {sy:.2f}, {sh:.2f})"
        )
    print("\nrouting per step: top-k experts, then weights over all private experts")
    for t in range(steps):
        top = out["topk_indices"][0, t].tolist()
        weights = " ".join(f"{w:.2f}" for w in out["router_weights"][0, t].tolist())
        print(f"  step {t + 1}: top-k {top}   weights [{weights}]")
    print("\nexpert proposals (final waypoint x, y):")
    for e in range(out["proposals"].shape[1]):
        x, y, _ = out["proposals"][0, e, -1].tolist()
        print(f"  expert {e}: ({x:.2f}, {y:.2f})")
    return 0
