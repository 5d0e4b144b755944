"""``artemis world``: generate synthetic NAVSIM-format data, list a split's tokens, or show one
token of any dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from artemis.core.config import DRIVING_COMMANDS
from artemis.world.navsim.scene import SceneFilter

GENERATE_HELP = """Generate a synthetic split in the NAVSIM/OpenScene layout: navsim_logs/<split>/*.pkl,
sensor_blobs/<split>/<log>/{CAM_*,MergedPointCloud}, maps/ (nuPlan gpkg). --scenes is the number
of LOGS (each 26-36 frames at 2 Hz, i.e. ~13-23 tokens with the navtrain filter)."""


# Scenes as `world show` and the listing cut them: navsim's 4 history + 10 future frames, a
# window at every frame (so every token with a full window is listed).
SHOW_FILTER = SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--image-size must look like 640x360, got {text!r}"
        ) from exc
    return w, h


def _cameras(text: str) -> tuple[str, ...]:
    """``CAM_F0,CAM_L0`` → names; ``WorldConfig.with_cameras`` checks them."""
    return tuple(n.strip() for n in text.split(",") if n.strip())


def _weights(text: str) -> dict[str, float]:
    """``cross=2,roundabout,merge=0.5`` → {name: weight}; a bare name weighs 1."""
    out: dict[str, float] = {}
    for item in (i.strip() for i in text.split(",") if i.strip()):
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = float(value) if value else 1.0
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{item!r}: expected NAME or NAME=WEIGHT") from exc
    if not out:
        raise argparse.ArgumentTypeError("expected NAME[=WEIGHT],...")
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis world", description="synthetic NAVSIM-format world")
    sub = p.add_subparsers(dest="action", required=True)
    g = sub.add_parser("generate", help="generate a synthetic split", description=GENERATE_HELP)
    g.add_argument("--out", required=True, type=Path, help="data root to write")
    g.add_argument("--split", required=True, help="split name, e.g. trainval or test")
    g.add_argument("--scenes", required=True, type=int, help="number of logs to generate")
    g.add_argument("--seed", required=True, type=int, help="seed (distinct per split)")
    g.add_argument(
        "--image-size",
        type=_size,
        default=None,
        help="raw camera size WxH (default 640x360; 1920x1080 is NAVSIM's native size)",
    )
    g.add_argument(
        "--cameras",
        type=_cameras,
        default=None,
        help="cameras to render, e.g. CAM_F0,CAM_L0,CAM_R0 (default: all 8; the logs list all "
        "8 and give the others no data_path)",
    )
    g.add_argument(
        "--layouts",
        type=_weights,
        default=None,
        help="scenario mix: road layouts and weights, e.g. cross=2,roundabout,t_junction "
        "(unnamed layouts are not drawn; default: all six, uniformly)",
    )
    g.add_argument(
        "--turns",
        type=_weights,
        default=None,
        help="scenario mix: the ego's turn at junctions, e.g. left=1,right=1,straight=0.5 "
        "(default: uniform over the exits)",
    )
    g.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    g.add_argument(
        "--no-sensors",
        action="store_true",
        help="write logs and maps only (no camera/LiDAR files): enough for `artemis eval`",
    )
    t = sub.add_parser(
        "tokens",
        help="list the tokens of a split: log, frame, command, layout",
        description="List the scene tokens of a split that `world show` and "
        "`artemis-client plan --scene` take (4 history + 10 future frames around each).",
    )
    t.add_argument("--data", required=True, type=Path, help="data root")
    t.add_argument("--split", required=True)
    t.add_argument(
        "--all-frames", action="store_true", help="every frame, also those without a full window"
    )
    t.add_argument("--command", choices=DRIVING_COMMANDS, help="only this driving command")
    t.add_argument("--json", action="store_true", help="JSON instead of a table")
    s = sub.add_parser("show", help="plot one token: cameras, LiDAR BEV, semantic BEV, trajectory")
    s.add_argument("token")
    s.add_argument("--data", required=True, type=Path)
    s.add_argument("--split", required=True)
    s.add_argument("--out", required=True, type=Path, help="PNG to write")
    return p


def generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from artemis.world.synthetic.config import WorldConfig
    from artemis.world.synthetic.generate import generate_split

    config = WorldConfig()
    if args.image_size:
        config = config.with_image_size(*args.image_size)
    try:
        if args.cameras is not None:
            config = config.with_cameras(args.cameras)
        if args.layouts or args.turns:
            config = config.with_mix(args.layouts, args.turns)
    except ValueError as exc:
        print(f"artemis world generate: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=args.scenes, desc=f"world {args.split}", unit="log")
    tokens = 0
    for summary in generate_split(
        args.out,
        args.split,
        args.scenes,
        args.seed,
        config,
        workers=args.workers,
        sensors=not args.no_sensors,
    ):
        tokens += len(summary["tokens"])
        bar.update(1)
    bar.close()
    print(f"wrote {args.scenes} logs ({tokens} frames) of split {args.split!r} to {args.out}")
    return 0


def tokens(args: argparse.Namespace) -> int:
    from artemis.world.tokens import format_json, format_table, list_tokens

    rows = list_tokens(args.data, args.split, None if args.all_frames else SHOW_FILTER)
    if args.command:
        rows = [r for r in rows if r.command == args.command]
    print(format_json(rows) if args.json else format_table(rows))
    return 0


def show(args: argparse.Namespace) -> int:
    """Render the 3 front cameras, the LiDAR BEV, the semantic BEV target and the GT trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from artemis.core.config import FeatureConfig
    from artemis.core.features import lidar_bev, stitch_cameras
    from artemis.world.navsim.scene import SceneLoader
    from artemis.world.targets import bev_semantic_target, trajectory_target

    loader = SceneLoader(args.data, args.split, SHOW_FILTER)
    scene = loader.get_scene(args.token)
    config = FeatureConfig()
    cur = scene.current_index
    images = {name: scene.camera_image(cur, name.upper()) for name in config.camera.cameras}
    stitched = stitch_cameras(images, config.camera)
    bev = lidar_bev(scene.lidar_points(cur).T, config.lidar)[-1]
    sem = bev_semantic_target(scene, config)
    traj = trajectory_target(scene, config)
    fig = plt.figure(figsize=(16, 9))
    grid = fig.add_gridspec(2, 3, height_ratios=[1, 1.6])
    for k, name in enumerate(config.camera.cameras):
        ax = fig.add_subplot(grid[0, k])
        ax.imshow(images[name])
        ax.set_title(name.upper())
        ax.axis("off")
    ax = fig.add_subplot(grid[1, 0])
    ax.imshow(stitched.transpose(1, 2, 0), aspect="auto")
    ax.set_title(f"stitched {stitched.shape[2]}x{stitched.shape[1]}")
    ax.axis("off")
    lc = config.lidar
    ax = fig.add_subplot(grid[1, 1])
    # Rows are x (forward), columns y (left): show forward up, left to the left.
    ax.imshow(
        np.flipud(np.fliplr(bev)), cmap="gray", extent=(lc.max_y, lc.min_y, lc.min_x, lc.max_x)
    )
    ax.plot(traj[:, 1], traj[:, 0], "r.-", label="GT trajectory")
    ax.set_xlim(lc.max_y, lc.min_y)
    ax.set_title("LiDAR BEV (above split height)")
    ax.set_xlabel("y [m] (left)")
    ax.set_ylabel("x [m] (forward)")
    tc = config.target
    ax = fig.add_subplot(grid[1, 2])
    half_w = tc.bev_width * tc.bev_pixel_size / 2
    ax.imshow(
        np.flipud(np.fliplr(sem)),
        cmap="tab10",
        vmin=0,
        vmax=9,
        extent=(half_w, -half_w, 0, tc.bev_height * tc.bev_pixel_size),
    )
    ax.plot(traj[:, 1], traj[:, 0], "w.-")
    ax.set_xlim(half_w, -half_w)
    ax.set_title("semantic BEV target + GT trajectory")
    v, _, command = scene.ego_status()
    fig.suptitle(
        f"{scene.log_name}  token {scene.token}  v={v[0]:.1f} m/s  command={np.asarray(command).tolist()}"
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


ACTIONS = {"generate": generate, "tokens": tokens, "show": show}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return ACTIONS[args.action](args)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        # KeyError included: an unknown token prints its message, not its repr.
        print(f"artemis world {args.action}: {exc}", file=sys.stderr)
        return 2
