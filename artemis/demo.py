"""``artemis demo``: the shipped bundle plans the shipped example scene; prints it and draws it.

The request goes through the service's own pipeline (decode → features → onnxruntime →
answer) in this process, without HTTP; ``make serve`` + ``artemis-client plan --folder
examples/scene`` does the same over HTTP. Needs the ``serve`` extra and the SDK with its
``plot`` extra (``make demo`` installs them); never torch.
"""

from __future__ import annotations

import argparse
import json
import sys
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_SCENE = ROOT / "examples" / "scene"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="artemis demo", description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, help="bundle directory (default: the demo bundle)")
    p.add_argument(
        "--scene", type=Path, default=EXAMPLE_SCENE, help="scene folder (default: examples/scene)"
    )
    p.add_argument("--out", type=Path, default=Path("demo_plan.png"), help="PNG to write")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    return p


def plan_scene(bundle: Path, scene: Path, threads: int):
    """(client request, client answer) of the scene folder, through the service pipeline."""
    from artemis.core.config import DRIVING_COMMANDS
    from artemis.service.diagnostics import RoutingDiagnostics
    from artemis.service.metrics import ServiceMetrics
    from artemis.service.pipeline import Planner
    from artemis.service.runtime import PlannerRuntime
    from artemis.service.schemas import PlanRequest
    from artemis.service.settings import ServiceSettings
    from artemis_client import request_from_folder
    from artemis_client.models import PlanResponse as ClientResponse

    request = request_from_folder(scene).options(proposals=True, perception=True).build()
    runtime = PlannerRuntime(bundle, intra_op_threads=threads)
    manifest = runtime.manifest
    defaults = ServiceSettings()
    planner = Planner(
        runtime,
        manifest,
        RoutingDiagnostics(manifest.experts.names, manifest.trajectory.num_poses, DRIVING_COMMANDS),
        ServiceMetrics(),
        max_samples=defaults.max_samples,
        max_image_pixels=defaults.max_image_pixels,
        digest=runtime.digest,
    )
    body = PlanRequest.model_validate(request.model_dump(mode="json"))
    answer = planner.plan(body, request_id=f"demo-{uuid.uuid4().hex[:8]}")
    return request, ClientResponse.model_validate(answer.model_dump(mode="json"))


def human_trajectory(scene: Path) -> np.ndarray | None:
    """The scene's ``human_trajectory`` [T, 3] from its ``scene.json``, if it has one."""
    info = json.loads((scene / "scene.json").read_text())
    human = info.get("human_trajectory")
    return None if human is None else np.asarray(human, dtype=np.float64)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        from artemis.service.settings import default_bundle_dir
        from artemis_client.plot import plot_plan
        from artemis_client.summary import summarize
    except ImportError as exc:
        print(f"artemis demo: {exc.name} is missing; `make demo` installs it", file=sys.stderr)
        return 2
    from artemis.core.manifest import BundleError

    bundle = args.bundle or default_bundle_dir()
    try:
        request, plan = plan_scene(bundle, args.scene, args.threads)
    except (BundleError, FileNotFoundError, ValueError) as exc:
        print(f"artemis demo: {exc}", file=sys.stderr)
        return 2
    reference = human_trajectory(args.scene)
    print(f"scene {args.scene} planned by the bundle {bundle}")
    print(summarize(plan, reference))
    print(f"plot: {plot_plan(request, plan, args.out, reference)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
