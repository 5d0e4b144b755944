"""``artemis-client``: call a running ARTEMIS service from the shell.

    artemis-client plan --url http://127.0.0.1:8000 --folder examples/scene --plot plan.png
    artemis-client plan --url U --scene DATA_DIR TOKEN [--split test] [--perception] [--json]
    artemis-client plan --url U --cam-l0 l.jpg --cam-f0 f.jpg --cam-r0 r.jpg --lidar x.pcd \\
        --velocity 5 0 --acceleration 0 0 --command straight [--proposals] [--plot out.png]
    artemis-client experts|model|health --url U

``plan`` prints a short summary (and where the plot went); ``--json`` prints the whole answer
as JSON instead. ``experts``, ``model`` and ``health`` print JSON.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from typing import Any

from artemis_client._core import RetryPolicy
from artemis_client.builders import (
    CAMERAS,
    PlanRequestBuilder,
    TokenNotFoundError,
    request_from_folder,
    request_from_scene,
)
from artemis_client.client import ArtemisClient
from artemis_client.errors import ArtemisError, ConnectionFailedError

ACTIONS = ("plan", "experts", "model", "health")
DEFAULT_URL = "http://127.0.0.1:8000"
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a writer whose reader left


def _parser(action: str | None = None) -> argparse.ArgumentParser:
    """The whole CLI's parser, or with ``action`` that action's own (for its usage line)."""
    parser = argparse.ArgumentParser(
        prog="artemis-client",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="action", required=True)
    for name in ACTIONS:
        p = sub.add_parser(name)
        p.add_argument(
            "--url",
            default=os.environ.get("ARTEMIS_URL", DEFAULT_URL),
            help=f"the service's address (default: $ARTEMIS_URL, else {DEFAULT_URL})",
        )
        p.add_argument(
            "--api-key",
            default=os.environ.get("ARTEMIS_API_KEY"),
            help="sent as a bearer token (default: $ARTEMIS_API_KEY)",
        )
        p.add_argument("--timeout", type=float, default=60.0, help="total timeout per request (s)")
        p.add_argument("--retries", type=int, default=3)
        if name == "plan":
            _plan_arguments(p)
        if name == action:
            return p
    return parser


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """The arguments; a flag the action does not know gets the action's usage, not the
    top level's (argparse hands unknown flags of a sub-command to the top parser)."""
    parser = _parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        _parser(action=args.action).error(f"unrecognized arguments: {' '.join(unknown)}")
    return args


def _plan_arguments(p: argparse.ArgumentParser) -> None:
    source = p.add_mutually_exclusive_group()
    source.add_argument("--scene", nargs=2, metavar=("DATA_DIR", "TOKEN"))
    source.add_argument(
        "--folder", metavar="DIR", help="a scene folder (CAM_L0/F0/R0.jpg, lidar.pcd, scene.json)"
    )
    p.add_argument("--split", default="test")
    for name in CAMERAS:
        p.add_argument(f"--{name.replace('_', '-')}", metavar="IMAGE")
    p.add_argument("--lidar", metavar="PCD")
    p.add_argument("--velocity", nargs=2, type=float, default=(0.0, 0.0))
    p.add_argument("--acceleration", nargs=2, type=float, default=(0.0, 0.0))
    p.add_argument(
        "--command", default="straight", choices=["left", "straight", "right", "unknown"]
    )
    p.add_argument("--proposals", action="store_true", help="one plan per expert")
    p.add_argument("--samples", type=int, default=0)
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--perception", action="store_true", help="also answer the BEV map and the agents seen"
    )
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="draw cameras, BEV (with what the model saw), proposals, routing; "
        "asks for proposals and perception",
    )
    p.add_argument("--json", action="store_true", help="print the whole answer as JSON")


def _builder(args: argparse.Namespace) -> PlanRequestBuilder:
    if args.scene:
        builder = request_from_scene(args.scene[0], args.split, args.scene[1])
    elif args.folder:
        builder = request_from_folder(args.folder)
    else:
        missing = [f"--{n.replace('_', '-')}" for n in (*CAMERAS, "lidar") if not getattr(args, n)]
        if missing:
            raise SystemExit(
                f"artemis-client plan: give --folder DIR, --scene DIR TOKEN or {' '.join(missing)}"
            )
        builder = PlanRequestBuilder().ego(args.velocity, args.acceleration, args.command)
        builder.cameras({name: getattr(args, name) for name in CAMERAS})
        builder.lidar(args.lidar)
    plot = bool(args.plot)
    return builder.options(
        proposals=args.proposals or plot,
        samples=args.samples,
        seed=args.seed,
        perception=args.perception or plot,
    )


def _plan(client: ArtemisClient, args: argparse.Namespace) -> tuple[Any, str]:
    """The answer (as JSON data) and its human summary."""
    from artemis_client.summary import summarize

    request = _builder(args).build()
    response = client.plan(request)
    text = summarize(response)
    if args.plot:
        from artemis_client.plot import plot_plan

        text += f"\nplot: {plot_plan(request, response, args.plot)}"
    return response.model_dump(mode="json", exclude_none=True), text


def _write(text: str) -> int:
    """Print to stdout; a reader that went away (``| head``) ends quietly."""
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # Python flushes stdout again at exit; point it at /dev/null so that is silent too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    return 0


PLOT_EXTRA_MISSING = (
    "artemis-client: --plot needs matplotlib, the SDK's plot extra: "
    "pip install 'artemis-client[plot]' (in this repository `make demo` adds it to .venv-serve)"
)


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    if getattr(args, "plot", None) and importlib.util.find_spec("matplotlib") is None:
        print(PLOT_EXTRA_MISSING, file=sys.stderr)
        return 2
    client = ArtemisClient(
        args.url,
        api_key=args.api_key,
        timeout_s=args.timeout,
        retry=RetryPolicy(max_retries=args.retries),
    )
    text = None
    try:
        with client:
            if args.action == "plan":
                result, text = _plan(client, args)
            elif args.action == "experts":
                result = client.experts().model_dump(mode="json")
            elif args.action == "model":
                result = client.model()
            else:
                result = client.health().model_dump(mode="json")
    except (ArtemisError, ValueError, FileNotFoundError, TokenNotFoundError) as exc:
        hint = " Point the client elsewhere with --url or ARTEMIS_URL."
        unreachable = isinstance(exc, ConnectionFailedError)
        print(f"artemis-client: {exc}{hint if unreachable else ''}", file=sys.stderr)
        return 1
    if text is not None and not args.json:
        return _write(text)
    if text is not None and args.plot:
        print(f"plot: {args.plot}", file=sys.stderr)
    return _write(json.dumps(result, indent=2))


if __name__ == "__main__":
    raise SystemExit(main())
