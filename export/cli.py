"""``artemis export``: checkpoint → ONNX bundle (perception, BEV keys/values, step encoder,
one graph per expert, step head, refinement, manifest; for a Transfuser-style checkpoint,
perception and its trajectory graph)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from pydantic import ValidationError

from artemis.core.manifest import GRAPH_GROUPS, BundleError, ExecutionPlan
from artemis.export.build import (
    DECODER_PRECISIONS,
    DEFAULT_EXECUTION,
    PRECISIONS,
    ExportOptions,
    export_bundle,
    model_from_checkpoint,
    read_checkpoint,
)
from artemis.export.bundle import checkpoint_provenance
from artemis.export.onnx_export import ATTENTION_OPSET, DEFAULT_OPSET, ExportError
from artemis.export.quantize import QuantizationConfig

DEFAULT_EXECUTION_TEXT = ", ".join(
    f"{group}={spec.provider}/{spec.precision}"
    for group, spec in ((g, getattr(DEFAULT_EXECUTION, g)) for g in GRAPH_GROUPS)
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="artemis export", description=__doc__)
    parser.add_argument("--checkpoint", type=Path, required=True, help="training checkpoint")
    parser.add_argument("--out", type=Path, required=True, help="bundle directory to write")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="perception")
    parser.add_argument(
        "--decoder-precision",
        choices=DECODER_PRECISIONS,
        default="fp32",
        help="expert graphs: int8 = dynamic int8 weights (measured in bench/results)",
    )
    parser.add_argument(
        "--calibration-data", type=Path, help="feature cache root for int8 calibration"
    )
    parser.add_argument("--split", help="cache split to calibrate on (with --calibration-data)")
    parser.add_argument(
        "--calibration-samples",
        type=int,
        default=QuantizationConfig.calibration_samples,
        help="samples used to calibrate int8",
    )
    parser.add_argument(
        "--opset",
        type=int,
        default=DEFAULT_OPSET,
        help="opset of the graphs planned on OpenVINO (its ONNX frontend lacks Attention)",
    )
    parser.add_argument(
        "--attention-opset",
        type=int,
        default=ATTENTION_OPSET,
        help="opset of the graphs planned on the CPU provider (23: fused Attention operator)",
    )
    parser.add_argument("--name", help="bundle name (default: artemis-<config name>)")
    parser.add_argument("--version", help="bundle version (default: the package version)")
    parser.add_argument("--data", help="training data description for the provenance")
    parser.add_argument(
        "--scores",
        type=Path,
        help="JSON {name: number} of figures measured on the checkpoint (recorded in the manifest)",
    )
    parser.add_argument(
        "--execution",
        action="append",
        default=[],
        metavar="GROUP=PROVIDER/PRECISION",
        help="preferred execution of a graph group (perception, decoder, refinement), e.g. "
        "perception=openvino/bf16 or decoder=cpu/fp32; repeatable (default: "
        + DEFAULT_EXECUTION_TEXT
        + ")",
    )
    parser.add_argument("--parity-batch", type=int, default=ExportOptions.parity_batch)
    parser.add_argument("--force", action="store_true", help="replace an existing bundle")
    return parser


def parse_execution(items: list[str]) -> ExecutionPlan:
    """``GROUP=PROVIDER/PRECISION`` items over the default plan; errors name the bad item."""
    plan = DEFAULT_EXECUTION.model_dump()
    for item in items:
        group, _, spec = item.partition("=")
        provider, _, precision = spec.partition("/")
        if group not in GRAPH_GROUPS or not provider:
            raise ValueError(
                f"--execution {item!r}: expected GROUP=PROVIDER[/PRECISION] with GROUP one of "
                f"{list(GRAPH_GROUPS)}"
            )
        plan[group] = {"provider": provider, "precision": precision or "fp32"}
    try:
        return ExecutionPlan.model_validate(plan)
    except ValidationError as exc:
        raise ValueError(f"--execution {items}: {exc.errors()[0]['msg']}") from None


def read_scores(path: Path) -> dict[str, float]:
    """A flat JSON object of finite numbers, with an error naming the file and the bad key."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--scores {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"--scores {path}: expected a JSON object of name -> number")
    scores: dict[str, float] = {}
    for key, value in data.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ValueError(f"--scores {path}: {key!r} is not a finite number: {value!r}")
        scores[str(key)] = float(value)
    return scores


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        options = ExportOptions(
            precision=args.precision,
            decoder_precision=args.decoder_precision,
            calibration_data=args.calibration_data,
            calibration_split=args.split,
            quantization=replace(
                QuantizationConfig(), calibration_samples=args.calibration_samples
            ),
            opset=args.opset,
            attention_opset=args.attention_opset,
            name=args.name,
            data=args.data,
            scores=read_scores(args.scores) if args.scores else None,
            parity_batch=args.parity_batch,
            execution=parse_execution(args.execution),
            force=args.force,
            **({"version": args.version} if args.version else {}),
        )
        payload = read_checkpoint(args.checkpoint)
        model = model_from_checkpoint(payload, args.checkpoint)
        provenance = checkpoint_provenance(payload, args.checkpoint, data=args.data)
        result = export_bundle(model, args.out, options, provenance=provenance)
    except (ExportError, BundleError, ValueError) as exc:
        print(f"artemis export: {exc}", file=sys.stderr)
        return 1
    manifest = result.manifest
    print(f"bundle {result.bundle} ({manifest.name} {manifest.version})")
    print(
        f"precision: perception {manifest.precision.perception}, "
        f"decoder {manifest.precision.decoder}"
    )
    print(
        f"preferred execution: {DEFAULT_EXECUTION_TEXT if not args.execution else args.execution}"
    )
    for _, spec in manifest.graphs.items():
        size = (result.bundle / spec.file).stat().st_size / 1e6
        print(f"  {spec.file:<20} {size:8.2f} MB  sha256 {spec.sha256[:16]}…")
    print(f"parity vs PyTorch: {result.parity.summary()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
