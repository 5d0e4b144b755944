"""Checkpoint → bundle: export the graphs, reduce perception's precision if asked, write the
manifest, check parity against the PyTorch model, and only then publish the directory.

The bundle is assembled in a hidden sibling directory and renamed into place, so a failed or
interrupted export never leaves a half-written bundle where the service would look.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from torch import nn

import artemis
from artemis.core.config import DRIVING_COMMANDS
from artemis.core.manifest import (
    MANIFEST_FILE,
    ExecutionPlan,
    ExecutionSpec,
    Manifest,
    PrecisionSpec,
    Provenance,
)
from artemis.core.provenance import git_commit
from artemis.export.bundle import write_manifest
from artemis.export.onnx_export import (
    ATTENTION_OPSET,
    DEFAULT_OPSET,
    ExportError,
    bundle_layout,
    expert_names,
    export_graphs,
)
from artemis.export.parity import FP32_TOLERANCE_M, ParityReport, check_parity, random_inputs
from artemis.export.quantize import (
    DECODER_INT8_METHOD,
    DECODER_INT8_WEIGHT_BITS,
    TRAJECTORY_INT8_METHOD,
    Features,
    QuantizationConfig,
    cache_calibration,
    convert_bf16_weights,
    quantize_decoder_int8,
    quantize_int8,
    random_calibration,
)
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig
from artemis.service.runtime import PlannerRuntime

PrecisionName = Literal["fp32", "int8", "bf16"]
DecoderPrecisionName = Literal["fp32", "int8"]
DECODER_PRECISIONS: tuple[str, ...] = ("fp32", "int8")
# The execution plan a bundle prefers (the service falls back to CPU fp32 where it cannot run
# it). Measured on a 2-core AMX Xeon in bench/results/providers.json: OpenVINO's bf16 path
# runs the paper perception about 5× faster than onnxruntime's CPU provider in fp32.
DEFAULT_EXECUTION = ExecutionPlan(perception=ExecutionSpec(provider="openvino", precision="bf16"))
PRECISIONS: tuple[str, ...] = ("fp32", "int8", "bf16")


@dataclass(frozen=True)
class ExportOptions:
    """What ``artemis export`` does. ``parity_batch`` random samples are planned by both
    pipelines after export (with proposals and ``parity_samples`` sampled plans); an fp32
    bundle whose waypoints differ by more than ``tolerance`` metres is refused."""

    precision: PrecisionName = "fp32"
    decoder_precision: DecoderPrecisionName = "fp32"
    calibration_data: Path | None = None
    calibration_split: str | None = None
    quantization: QuantizationConfig = field(default_factory=QuantizationConfig)
    opset: int = DEFAULT_OPSET
    attention_opset: int = ATTENTION_OPSET
    name: str | None = None
    version: str = artemis.__version__
    data: str | None = None
    scores: dict[str, float] | None = None
    parity_batch: int = 2
    parity_samples: int = 1
    parity_seed: int = 0
    tolerance: float = FP32_TOLERANCE_M
    execution: ExecutionPlan = field(default_factory=lambda: DEFAULT_EXECUTION)
    force: bool = False

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision {self.precision!r}; expected one of {PRECISIONS}")
        if self.decoder_precision not in DECODER_PRECISIONS:
            raise ValueError(
                f"decoder precision {self.decoder_precision!r}; expected one of "
                f"{DECODER_PRECISIONS}"
            )
        if (self.calibration_data is None) != (self.calibration_split is None):
            raise ValueError("--calibration-data and --split go together")
        if self.calibration_data is not None and self.precision != "int8":
            raise ValueError("calibration data is only used by --precision int8")
        if self.parity_batch < 1:
            raise ValueError(f"parity_batch must be >= 1, got {self.parity_batch}")


@dataclass(frozen=True)
class ExportResult:
    bundle: Path
    manifest: Manifest
    parity: ParityReport


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A ``torch.save`` dict with at least ``config`` and ``model`` (weights only, no code)."""
    if not path.is_file():
        raise ExportError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ExportError(f"checkpoint {path} is unreadable ({exc})") from exc
    if not isinstance(payload, dict):
        raise ExportError(f"checkpoint {path} is not a dict")
    missing = [k for k in ("config", "model") if k not in payload]
    if missing:
        raise ExportError(f"checkpoint {path} lacks {missing}")
    return payload


def model_from_checkpoint(payload: dict[str, Any], path: Path) -> ArtemisModel:
    try:
        config = ArtemisConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as exc:
        raise ExportError(f"checkpoint {path}: its config is invalid ({exc})") from exc
    model = ArtemisModel(config)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as exc:
        raise ExportError(f"checkpoint {path}: weights do not fit its config ({exc})") from exc
    return model.eval()


def _publishable(folder: Path) -> None:
    """The mode ``mkdir`` would give (``mkdtemp`` makes the folder private, 0700): a bundle is
    read by the service's user, e.g. a container's non-root one."""
    umask = os.umask(0)
    os.umask(umask)
    folder.chmod(0o777 & ~umask)


def _prepare_target(out_dir: Path, force: bool) -> None:
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise ExportError(f"output {out_dir} exists and is not a directory")
    if not any(out_dir.iterdir()):
        out_dir.rmdir()
        return
    if not force:
        raise ExportError(f"output {out_dir} is not empty; pass --force to replace the bundle")
    if not (out_dir / MANIFEST_FILE).is_file():
        raise ExportError(f"refusing to replace {out_dir}: it holds no {MANIFEST_FILE}")
    shutil.rmtree(out_dir)


def reduce_perception_precision(
    work: Path,
    config: ArtemisConfig,
    options: ExportOptions,
    samples: Sequence[Features] | None = None,
    source: str | None = None,
) -> PrecisionSpec:
    """Replace work/perception.onnx by its int8 or bf16 variant; returns the precision spec.

    int8 calibrates on ``samples`` (described by ``source``) when given, else on the options'
    feature cache split, else on random feature tensors.
    """
    if options.precision == "fp32":
        return PrecisionSpec()
    if samples is not None and not source:
        raise ValueError("explicit calibration samples need a source description")
    fp32 = work / "perception.fp32.onnx"
    (work / "perception.onnx").rename(fp32)
    quant = options.quantization
    if options.precision == "bf16":
        convert_bf16_weights(fp32, work / "perception.onnx", quant)
        fp32.unlink()
        return PrecisionSpec(perception="bf16", method=quant.describe_bf16())
    if samples is None and options.calibration_data is not None:
        samples = cache_calibration(
            options.calibration_data,
            options.calibration_split or "",
            config.features,
            quant.calibration_samples,
        )
        source = f"feature cache {options.calibration_data.name}/{options.calibration_split}"
    elif samples is None:
        samples = random_calibration(config.features, quant.calibration_samples)
        source = "random feature tensors (no calibration data given)"
    calibration = f"{source}, {len(samples)} samples"
    quantize_int8(fp32, work / "perception.onnx", samples, quant)
    fp32.unlink()
    return PrecisionSpec(perception="int8", method=quant.describe_int8(), calibration=calibration)


def reduce_decoder_precision(
    work: Path, config: ArtemisConfig, options: ExportOptions, precision: PrecisionSpec
) -> PrecisionSpec:
    """Replace every expert graph in ``work`` (the Transfuser-style ``trajectory`` graph) by
    its int8 variant when asked."""
    if options.decoder_precision == "fp32":
        return precision
    planner = config.planner
    transfuser = bundle_layout(config.planner) == "transfuser"
    names = (
        ("trajectory",)
        if transfuser
        else expert_names(planner.num_private_experts, planner.num_shared_experts)
    )
    for name in names:
        fp32 = work / f"{name}.fp32.onnx"
        (work / f"{name}.onnx").rename(fp32)
        quantize_decoder_int8(fp32, work / f"{name}.onnx")
        fp32.unlink()
    decoder_method = TRAJECTORY_INT8_METHOD if transfuser else DECODER_INT8_METHOD
    method = "; ".join(m for m in (precision.method, decoder_method) if m)
    return precision.model_copy(
        update={
            "decoder": "int8",
            "method": method,
            "decoder_weight_bits": DECODER_INT8_WEIGHT_BITS,
        }
    )


def export_bundle(
    model: ArtemisModel,
    out_dir: Path,
    options: ExportOptions,
    *,
    provenance: Provenance | None = None,
) -> ExportResult:
    """Export ``model`` as a bundle in ``out_dir`` (see the module docstring)."""
    config = model.config
    out_dir = Path(out_dir)
    _prepare_target(out_dir, options.force)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        export_graphs(
            model,
            work,
            options.opset,
            attention_opset=options.attention_opset,
            execution=options.execution,
        )
        precision = reduce_perception_precision(work, config, options)
        precision = reduce_decoder_precision(work, config, options, precision)
        command_to_expert = dict(zip(DRIVING_COMMANDS, config.planner.command_experts))
        provenance = provenance or Provenance(data=options.data, commit=git_commit())
        manifest = write_manifest(
            work,
            config,
            name=options.name or f"artemis-{config.name}",
            version=options.version,
            command_to_expert=command_to_expert,
            precision=precision,
            provenance=provenance,
            scores=options.scores,
            execution=options.execution,
        )
        parity = bundle_parity(model, work, options)
        if precision.perception == precision.decoder == "fp32" and not parity.ok:
            raise ExportError(
                f"parity check failed (tolerance {options.tolerance} m): {parity.summary()}"
            )
        manifest = manifest.model_copy(update={"parity": parity.as_dict()})
        (work / MANIFEST_FILE).write_text(manifest.to_json())
        _publishable(work)
        work.rename(out_dir)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return ExportResult(bundle=out_dir, manifest=manifest, parity=parity)


def bundle_parity(model: nn.Module, bundle: Path, options: ExportOptions) -> ParityReport:
    """Plan random inputs with the bundle (onnxruntime's CPU provider) and the model
    (PyTorch) and compare: the gate checks the graphs, not a reduced-precision provider."""
    runtime = PlannerRuntime(bundle, intra_op_threads=1, provider="cpu")
    inputs = random_inputs(model, options.parity_batch, seed=options.parity_seed)
    return check_parity(
        model,
        runtime,
        inputs,
        proposals=True,
        samples=options.parity_samples,
        seed=options.parity_seed,
        tolerance=options.tolerance,
    )
