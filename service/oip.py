"""The served bundle as an Open Inference Protocol v2 model: its inputs and outputs, an
inference request turned into the request ``/plan`` plans, and the plan turned into tensors.

Inputs (the native request's fields): one ``BYTES [1]`` tensor per camera of the bundle,
named as the camera (the JPEG or PNG file: raw in binary data, standard padded base64 text in
JSON data, as ``/plan``'s two bodies take it), ``lidar`` ``FP32 [N, C]`` (x y z first, C in
3..64), ``velocity`` and ``acceleration`` ``FP32 [2]``, and ``driving_command`` ``BYTES [1]``
(``left``, ``straight``, ``right`` or ``unknown``). The request's ``parameters`` are
``/plan``'s options (``proposals``, ``samples``, ``seed``, ``perception``) and the binary
extension's ``binary_data_output``.

Outputs: ``trajectory``, ``initial_trajectory`` and ``uncertainty`` (σ) ``FP32 [T, 3]``
(x, y, heading per waypoint), ``router_weights`` ``FP32 [T, E]``, ``top_k`` ``INT64 [T, k]``
and ``top_k_experts`` ``BYTES [T, k]``; with the parameters that ask for them ``proposals``
``FP32 [E, T, 3]``, ``samples`` ``FP32 [S, T, 3]``, ``bev_semantic`` ``UINT8 [H, W]`` (the
class index per cell, drawn as ``/plan``'s PNG) and ``agents`` ``FP32 [A, 6]`` (x, y,
heading, length, width, score; best first). The values are ``/plan``'s answer for the same
request, as float32.
"""

from __future__ import annotations

import base64
import io
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image
from pydantic import BaseModel, ConfigDict

from artemis.core.config import FeatureConfig
from artemis.core.manifest import Manifest
from artemis.service.errors import ApiError, name_list
from artemis.service.oip_tensors import (
    BINARY_DATA,
    BINARY_DATA_OUTPUT,
    BINARY_DATA_SIZE,
    BYTES,
    InferBody,
    InferRequestIn,
    TensorIn,
    TensorOut,
    bytes_values,
    fp32_numbers,
    fp32_values,
    has_data,
    invalid,
)
from artemis.service.parsing import BinaryPlanRequest, RawLidar, validated
from artemis.service.schemas import (
    MAX_LIDAR_FIELDS,
    MIN_LIDAR_FIELDS,
    EgoIn,
    OptionsIn,
    PlanResponse,
    Pose,
)

PLATFORM = "artemis_onnxruntime"
POSE_FIELDS = 3  # x, y, heading
AGENT_FIELDS = 6  # x, y, heading, length, width, score
OPTION_OUTPUTS = {
    "proposals": ("proposals",),
    "samples": ("samples",),
    "perception": ("bev_semantic", "agents"),
}


@dataclass(frozen=True)
class TensorSpec:
    """A tensor of the model: name, datatype and shape (-1 where the size varies)."""

    name: str
    datatype: str
    shape: tuple[int, ...]

    def metadata(self) -> dict[str, object]:
        return {"name": self.name, "datatype": self.datatype, "shape": list(self.shape)}


@dataclass(frozen=True)
class Wanted:
    """What an inference request asks back: its id, the outputs and which go in binary."""

    id: str | None
    outputs: tuple[str, ...]
    binary: frozenset[str]


def model_inputs(cameras: Sequence[str]) -> tuple[TensorSpec, ...]:
    return (
        *(TensorSpec(name, BYTES, (1,)) for name in cameras),
        TensorSpec("lidar", "FP32", (-1, -1)),
        TensorSpec("velocity", "FP32", (2,)),
        TensorSpec("acceleration", "FP32", (2,)),
        TensorSpec("driving_command", BYTES, (1,)),
    )


def model_outputs(manifest: Manifest, features: FeatureConfig) -> tuple[TensorSpec, ...]:
    steps, experts = manifest.trajectory.num_poses, manifest.experts.num_private
    top_k, target = manifest.experts.top_k, features.target
    return (
        TensorSpec("trajectory", "FP32", (steps, POSE_FIELDS)),
        TensorSpec("initial_trajectory", "FP32", (steps, POSE_FIELDS)),
        TensorSpec("uncertainty", "FP32", (steps, POSE_FIELDS)),
        TensorSpec("router_weights", "FP32", (steps, experts)),
        TensorSpec("top_k", "INT64", (steps, top_k)),
        TensorSpec("top_k_experts", BYTES, (steps, top_k)),
        TensorSpec("proposals", "FP32", (experts, steps, POSE_FIELDS)),
        TensorSpec("samples", "FP32", (-1, steps, POSE_FIELDS)),
        TensorSpec("bev_semantic", "UINT8", (target.bev_height, target.bev_width)),
        TensorSpec("agents", "FP32", (target.num_agents, AGENT_FIELDS)),
    )


def _poses(poses: Sequence[Pose]) -> np.ndarray:
    return np.array([[p.x, p.y, p.heading] for p in poses], dtype=np.float32)


def _class_map(png: str) -> np.ndarray:
    with Image.open(io.BytesIO(base64.b64decode(png))) as image:
        return np.asarray(image, dtype=np.uint8)


def _output_values(plan: PlanResponse, name: str) -> np.ndarray:
    """The named output of the plan, from ``/plan``'s answer."""
    routing = plan.routing
    if name in ("trajectory", "initial_trajectory", "uncertainty"):
        return _poses(getattr(plan, name))
    if name == "router_weights":
        return np.array([step.weights for step in routing], dtype=np.float32)
    if name == "top_k":
        return np.array([step.top_k for step in routing], dtype=np.int64)
    if name == "top_k_experts":
        return np.array([step.experts for step in routing], dtype=str)
    if name == "proposals":
        return np.stack([_poses(p.trajectory) for p in plan.proposals])
    if name == "samples":
        return np.stack([_poses(sample) for sample in plan.samples])
    if name == "bev_semantic":
        return _class_map(plan.perception.bev_semantic.png)
    agents = plan.perception.agents
    fields = ("x", "y", "heading", "length", "width", "score")
    return np.array([[getattr(a, f) for f in fields] for a in agents], dtype=np.float32)


class OipModel:
    """The served bundle under the protocol: its name, version and tensors."""

    def __init__(self, manifest: Manifest, features: FeatureConfig) -> None:
        self.name = manifest.name
        self.version = manifest.version
        self.cameras = tuple(features.camera.cameras)
        self.inputs = model_inputs(self.cameras)
        self.outputs = model_outputs(manifest, features)
        self._outputs = {spec.name: spec for spec in self.outputs}

    def metadata(self) -> dict[str, object]:
        return {
            "name": self.name,
            "versions": [self.version],
            "platform": PLATFORM,
            "inputs": [spec.metadata() for spec in self.inputs],
            "outputs": [spec.metadata() for spec in self.outputs],
        }

    def serves(self, name: str, version: str | None) -> bool:
        return name == self.name and version in (None, self.version)

    def computed(self, options: OptionsIn) -> tuple[str, ...]:
        """The outputs a request with ``options`` computes, in the metadata's order."""
        extra = {
            name
            for option, names in OPTION_OUTPUTS.items()
            if getattr(options, option)
            for name in names
        }
        always = {spec.name for spec in self.outputs} - {
            name for names in OPTION_OUTPUTS.values() for name in names
        }
        return tuple(spec.name for spec in self.outputs if spec.name in always | extra)

    def plan_request(self, body: InferBody) -> tuple[BinaryPlanRequest, Wanted]:
        """The request ``/plan`` plans, and what to answer (422 naming the field)."""
        request = body.request
        if request.model_name is not None and request.model_name != self.name:
            raise invalid("model_name", f"{request.model_name!r}, but the URL names {self.name!r}")
        tensors = self._tensors(request.inputs, body.raw)
        parameters = dict(request.parameters or {})
        binary_output = parameters.pop(BINARY_DATA_OUTPUT, False)
        if type(binary_output) is not bool:
            raise invalid(f"parameters.{BINARY_DATA_OUTPUT}", "must be a boolean")
        options = validated(_Parameters, {"parameters": parameters}).parameters
        ego = validated(
            EgoIn,
            {
                "velocity": self._floats(tensors["velocity"]),
                "acceleration": self._floats(tensors["acceleration"]),
                "driving_command": self._text(tensors["driving_command"], "driving_command"),
            },
        )
        lidar = self._lidar(*tensors["lidar"])
        cameras = {name: self._camera(*tensors[name]) for name in self.cameras}
        plan = BinaryPlanRequest(ego=ego, cameras=cameras, lidar=lidar, options=options)
        return plan, self._wanted(request, options, binary_output)

    def _tensors(
        self, inputs: Sequence[TensorIn], raw: Sequence[bytes | None]
    ) -> dict[str, tuple[TensorIn, bytes | None]]:
        names = [tensor.name for tensor in inputs]
        repeated = [name for name, count in Counter(names).items() if count > 1]
        if repeated:
            raise invalid("inputs", f"{name_list(repeated)} given more than once")
        expected = [spec.name for spec in self.inputs]
        missing = [name for name in expected if name not in names]
        if missing:
            raise invalid("inputs", f"missing {missing}; expected {expected}")
        unknown = sorted(set(names) - set(expected))
        if unknown:
            raise invalid("inputs", f"unknown {name_list(unknown)}; expected {expected}")
        by_name = dict(zip(names, zip(inputs, raw, strict=True), strict=True))
        for spec in self.inputs:
            self._check(spec, *by_name[spec.name])
        return by_name

    @staticmethod
    def _check(spec: TensorSpec, tensor: TensorIn, raw: bytes | None) -> None:
        field = spec.name
        unknown = sorted(set(tensor.parameters or {}) - {BINARY_DATA_SIZE})
        if unknown:
            raise invalid(f"{field}.parameters", f"unknown {name_list(unknown)}")
        if tensor.datatype != spec.datatype:
            raise invalid(field, f"datatype {tensor.datatype!r}, expected {spec.datatype}")
        shape = tensor.shape
        fits = len(shape) == len(spec.shape) and all(
            want in (-1, got) for want, got in zip(spec.shape, shape, strict=True)
        )
        if not fits:
            raise invalid(field, f"shape {shape}, expected {list(spec.shape)}")
        has_data(tensor, raw, field)

    @staticmethod
    def _floats(item: tuple[TensorIn, bytes | None]) -> list[float]:
        tensor, raw = item
        return fp32_numbers(tensor, raw, tensor.name)

    @staticmethod
    def _text(item: tuple[TensorIn, bytes | None], field: str) -> str:
        tensor, raw = item
        (value,) = bytes_values(tensor, raw, field)
        if isinstance(value, str):
            return value
        try:
            return value.decode("utf-8")
        except UnicodeDecodeError:
            raise invalid(field, "is not UTF-8 text") from None

    @staticmethod
    def _camera(tensor: TensorIn, raw: bytes | None) -> str | bytes:
        """The camera's file: raw bytes as they came, JSON text as base64 for decoding."""
        (value,) = bytes_values(tensor, raw, tensor.name)
        return value

    @staticmethod
    def _lidar(tensor: TensorIn, raw: bytes | None) -> RawLidar:
        points, fields = tensor.shape
        if not MIN_LIDAR_FIELDS <= fields <= MAX_LIDAR_FIELDS:
            raise invalid(
                "lidar",
                f"shape {tensor.shape}: {fields} values per point, expected "
                f"{MIN_LIDAR_FIELDS}..{MAX_LIDAR_FIELDS} (x y z first)",
            )
        if points < 1:
            raise invalid("lidar", f"shape {tensor.shape}: no points")
        values = fp32_values(tensor, raw, "lidar")
        data = values if isinstance(values, bytes) else values.astype("<f4").tobytes()
        return RawLidar(points=data, num_fields=fields)

    def _wanted(self, request: InferRequestIn, options: OptionsIn, binary_output: bool) -> Wanted:
        computed = self.computed(options)
        asked = request.outputs
        if asked is None:
            binary = frozenset(computed) if binary_output else frozenset()
            return Wanted(request.id, computed, binary)
        names = [output.name for output in asked]
        repeated = [name for name, count in Counter(names).items() if count > 1]
        if repeated:
            raise invalid("outputs", f"{name_list(repeated)} asked more than once")
        binary = set()
        for i, output in enumerate(asked):
            if output.name not in self._outputs:
                raise invalid(
                    f"outputs.{i}.name",
                    f"unknown output {output.name!r}; expected one of {list(self._outputs)}",
                )
            if output.name not in computed:
                option = next(o for o, names in OPTION_OUTPUTS.items() if output.name in names)
                raise invalid(
                    f"outputs.{i}.name", f"{output.name!r} needs the parameter {option!r}"
                )
            parameters = dict(output.parameters or {})
            flag = parameters.pop(BINARY_DATA, binary_output)
            if parameters:
                raise invalid(f"outputs.{i}.parameters", f"unknown {name_list(sorted(parameters))}")
            if type(flag) is not bool:
                raise invalid(f"outputs.{i}.parameters.{BINARY_DATA}", "must be a boolean")
            if flag:
                binary.add(output.name)
        return Wanted(request.id, tuple(names), frozenset(binary))

    def outputs_of(self, plan: PlanResponse, wanted: Wanted) -> list[TensorOut]:
        """The wanted outputs of ``plan`` as tensors."""
        return [
            TensorOut(name, self._outputs[name].datatype, _output_values(plan, name))
            for name in wanted.outputs
        ]

    def response_header(self, plan: PlanResponse, wanted: Wanted) -> dict[str, object]:
        return {
            "model_name": self.name,
            "model_version": self.version,
            "id": wanted.id if wanted.id is not None else plan.request_id,
            "parameters": {"request_id": plan.request_id},
        }


class _Parameters(BaseModel):
    """The request's ``parameters``: ``/plan``'s options (errors name ``parameters.…``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    parameters: OptionsIn


def missing_model(model: OipModel, name: str, version: str | None) -> ApiError:
    """404 for a path naming another model or version than the bundle's."""
    asked = name if version is None else f"{name} version {version}"
    return ApiError(
        404,
        "not_found",
        f"model {asked!r} is not served; this service serves {model.name!r} version "
        f"{model.version!r}",
    )
