"""``artemis-client``: call a running ARTEMIS service from the shell.

    artemis-client plan --url http://127.0.0.1:8000 --scene DATA_DIR TOKEN [--split test]
    artemis-client plan --url U --cam-l0 l.jpg --cam-f0 f.jpg --cam-r0 r.jpg --lidar x.pcd \
        --velocity 5 0 --acceleration 0 0 --command straight [--proposals] [--plot out.png]
    artemis-client experts|model|health --url U
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from artemis_client._core import RetryPolicy
from artemis_client.builders import PlanRequestBuilder, request_from_scene
from artemis_client.client import ArtemisClient
from artemis_client.errors import ArtemisError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="artemis-client",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="action", required=True)
    for name in ("plan", "experts", "model", "health"):
        p = sub.add_parser(name)
        p.add_argument("--url", default=os.environ.get("ARTEMIS_URL", "http://127.0.0.1:8000"))
        p.add_argument("--api-key", default=os.environ.get("ARTEMIS_API_KEY"))
        p.add_argument("--timeout", type=float, default=60.0, help="total timeout per request (s)")
        p.add_argument("--retries", type=int, default=3)
        if name == "plan":
            p.add_argument("--scene", nargs=2, metavar=("DATA_DIR", "TOKEN"))
            p.add_argument("--split", default="test")
            for cam in ("l0", "f0", "r0"):
                p.add_argument(f"--cam-{cam}", metavar="IMAGE")
            p.add_argument("--lidar", metavar="PCD")
            p.add_argument("--velocity", nargs=2, type=float, default=(0.0, 0.0))
            p.add_argument("--acceleration", nargs=2, type=float, default=(0.0, 0.0))
            p.add_argument(
                "--command", default="straight", choices=["left", "straight", "right", "unknown"]
            )
            p.add_argument("--proposals", action="store_true", help="one plan per expert")
            p.add_argument("--samples", type=int, default=0)
            p.add_argument("--seed", type=int)
            p.add_argument("--plot", metavar="PNG", help="draw cameras, BEV, proposals, routing")
    return parser


def _builder(args: argparse.Namespace) -> PlanRequestBuilder:
    if args.scene:
        builder = request_from_scene(args.scene[0], args.split, args.scene[1])
    else:
        missing = [
            f"--{n}" for n in ("cam_l0", "cam_f0", "cam_r0", "lidar") if not getattr(args, n)
        ]
        if missing:
            raise SystemExit(f"artemis-client plan: give --scene DIR TOKEN or {' '.join(missing)}")
        builder = PlanRequestBuilder().ego(args.velocity, args.acceleration, args.command)
        builder.cameras({"cam_l0": args.cam_l0, "cam_f0": args.cam_f0, "cam_r0": args.cam_r0})
        builder.lidar(args.lidar)
    proposals = args.proposals or bool(args.plot)
    return builder.options(proposals=proposals, samples=args.samples, seed=args.seed)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    client = ArtemisClient(
        args.url,
        api_key=args.api_key,
        timeout_s=args.timeout,
        retry=RetryPolicy(max_retries=args.retries),
    )
    try:
        with client:
            if args.action == "plan":
                request = _builder(args).build()
                response = client.plan(request)
                result = response.model_dump(mode="json", exclude_none=True)
                if args.plot:
                    from artemis_client.plot import plot_plan

                    plot_plan(request, response, args.plot)
            elif args.action == "experts":
                result = client.experts().model_dump(mode="json")
            elif args.action == "model":
                result = client.model()
            else:
                result = client.health().model_dump(mode="json")
    except (ArtemisError, ValueError, FileNotFoundError, KeyError) as exc:
        print(f"artemis-client: {exc}", file=sys.stderr)
        return 1
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
