"""Execution provider and precision per graph group, resolved once at start-up.

Three inputs decide: the bundle's preferred :class:`ExecutionPlan` (measured at export), what
the operator asks for (``--provider`` / ``--precision``, "auto" leaves the choice to the plan)
and what this machine can do (``onnxruntime-openvino`` installed, a CPU with AMX or
AVX512-BF16 for bf16). Where the plan cannot run here the group falls back to onnxruntime's
CPU provider in fp32 and the reason is kept, so the service logs it once and ``/model`` and
``/metrics`` report what really runs. An explicit request the machine cannot honour is an
error, never a silent downgrade.

``onnxruntime-openvino`` and ``onnxruntime`` install the same ``onnxruntime`` module: a venv
has one or the other (the ``serve-openvino`` extra is the former).
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import onnxruntime as ort

from artemis.core.manifest import GRAPH_GROUPS, ExecutionPlan, ExecutionSpec, PrecisionSpec

CPU_PROVIDER = "CPUExecutionProvider"
OPENVINO_PROVIDER = "OpenVINOExecutionProvider"
ProviderChoice = Literal["auto", "cpu", "openvino"]
PrecisionChoice = Literal["auto", "fp32", "bf16"]
PROVIDER_CHOICES: tuple[str, ...] = ("auto", "cpu", "openvino")
PRECISION_CHOICES: tuple[str, ...] = ("auto", "fp32", "bf16")
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
# x86 int8 dot-product instructions that sum u8×s8 products in int32 (no int16 saturation).
INT8_DOT_CPU_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")
X86_MACHINES = ("x86_64", "amd64", "i686", "i386")
CPUINFO = Path("/proc/cpuinfo")
# OpenVINO's CPU plugin fails to compile some bf16 decoder graphs with its "snippets"
# subgraph fusion ("BrgemmCopyB expression is not found"); without it they compile and run.
OPENVINO_BF16_CONFIG: dict[str, str] = {
    "INFERENCE_PRECISION_HINT": "bf16",
    "SNIPPETS_MODE": "DISABLE",
}
OPENVINO_FP32_CONFIG: dict[str, str] = {"INFERENCE_PRECISION_HINT": "f32"}


class ExecutionError(RuntimeError):
    """The requested provider or precision cannot run on this machine."""


@dataclass(frozen=True)
class Resolved:
    """What one graph group runs on; ``fallback`` says why it is not the plan's choice."""

    provider: str
    precision: str
    fallback: str | None = None

    def describe(self) -> dict[str, Any]:
        return {"provider": self.provider, "precision": self.precision, "fallback": self.fallback}


def cpu_flags(cpuinfo: Path = CPUINFO) -> set[str]:
    """The CPU feature flags of the first processor in ``/proc/cpuinfo`` (empty elsewhere)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def cpu_has_bf16(flags: set[str] | None = None) -> bool:
    flags = cpu_flags() if flags is None else flags
    return any(flag in flags for flag in BF16_CPU_FLAGS)


def cpu_has_int8_dot(flags: set[str] | None = None) -> bool:
    flags = cpu_flags() if flags is None else flags
    return any(flag in flags for flag in INT8_DOT_CPU_FLAGS)


def int8_saturation_warning(
    precision: PrecisionSpec, flags: set[str] | None = None, machine: str | None = None
) -> str | None:
    """Why an int8 decoder would plan inaccurately on this CPU, or None.

    Without VNNI or AMX-INT8, onnxruntime's x86 u8×s8 kernel adds pairs of products in int16,
    which weights using all 8 bits saturate (bundles exported before 7-bit weights)."""
    if not precision.full_range_int8_decoder:
        return None
    machine = (platform.machine() if machine is None else machine).lower()
    if machine not in X86_MACHINES or cpu_has_int8_dot(flags):
        return None
    return (
        "the int8 decoder's weights use the full 8-bit range and this CPU has neither VNNI nor "
        "AMX-INT8: onnxruntime's u8×s8 kernels saturate their int16 sums here (an expert's "
        "output off by several % of its range); re-export the bundle, whose int8 weights then "
        "use 7 bits"
    )


def openvino_installed() -> bool:
    return OPENVINO_PROVIDER in ort.get_available_providers()


def _resolve_one(
    preferred: ExecutionSpec,
    provider: str,
    precision: str,
    *,
    openvino: bool,
    bf16: bool,
) -> Resolved:
    want_provider = preferred.provider if provider == "auto" else provider
    want_precision = preferred.precision if precision == "auto" else precision
    if want_provider == "cpu" and want_precision == "bf16":
        if precision == "bf16":
            raise ExecutionError("--precision bf16 needs --provider openvino (CPU EP is fp32)")
        want_precision = "fp32"
    if want_provider == "openvino" and not openvino:
        if provider == "openvino":
            raise ExecutionError(
                "--provider openvino: onnxruntime-openvino is not installed (pip install "
                "'artemis-planner[serve-openvino]' in a venv without plain onnxruntime)"
            )
        return Resolved("cpu", "fp32", "onnxruntime-openvino is not installed")
    if want_precision == "bf16" and not bf16:
        if precision == "bf16":
            raise ExecutionError("--precision bf16: this CPU has neither AMX-BF16 nor AVX512-BF16")
        return Resolved(want_provider, "fp32", "this CPU has neither AMX-BF16 nor AVX512-BF16")
    return Resolved(want_provider, want_precision)


def resolve_execution(
    plan: ExecutionPlan,
    provider: str = "auto",
    precision: str = "auto",
    *,
    openvino: bool | None = None,
    bf16: bool | None = None,
) -> dict[str, Resolved]:
    """Group → :class:`Resolved` (see the module docstring)."""
    if provider not in PROVIDER_CHOICES:
        raise ExecutionError(f"provider {provider!r}; expected one of {list(PROVIDER_CHOICES)}")
    if precision not in PRECISION_CHOICES:
        raise ExecutionError(f"precision {precision!r}; expected one of {list(PRECISION_CHOICES)}")
    openvino = openvino_installed() if openvino is None else openvino
    bf16 = cpu_has_bf16() if bf16 is None else bf16
    return {
        group: _resolve_one(getattr(plan, group), provider, precision, openvino=openvino, bf16=bf16)
        for group in GRAPH_GROUPS
    }


def session_providers(resolved: Resolved, threads: int | None) -> list[Any]:
    """The ``providers`` argument of ``ort.InferenceSession`` for a resolved group."""
    if resolved.provider == "cpu":
        return [CPU_PROVIDER]
    config = OPENVINO_BF16_CONFIG if resolved.precision == "bf16" else OPENVINO_FP32_CONFIG
    options: dict[str, str] = {"device_type": "CPU", "load_config": json.dumps({"CPU": config})}
    if threads is not None:
        options["num_of_threads"] = str(threads)
    return [(OPENVINO_PROVIDER, options), CPU_PROVIDER]
