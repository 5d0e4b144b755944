"""The bundle manifest: what ``artemis export`` writes and the service loads (DESIGN.md "The bundle").

A bundle is a directory holding ``manifest.json`` plus the three ONNX graphs it names
(``perception``, ``decoder_step``, ``refinement``). The manifest is the single description of the
bundle: model config, preprocessing parameters, trajectory sampling, expert layout, every graph's
file, sha256 and I/O signature, the precision of each graph and the provenance.

Torch- and onnx-free on purpose: the service imports it. :func:`load_bundle_manifest` is the one
gate; every problem surfaces as a :class:`BundleError` whose message names the file or field.

The JSON key ``model_config`` is exposed as the attribute ``Manifest.config`` because pydantic v2
reserves ``model_config`` on every model.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from artemis.core.config import DRIVING_COMMANDS

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = 1
GRAPH_NAMES: tuple[str, ...] = ("perception", "decoder_step", "refinement")
HASH_CHUNK_BYTES = 1 << 20

# The I/O names of each graph: the exporter writes them, the runtime drives them.
PERCEPTION_INPUTS: tuple[str, ...] = ("camera", "lidar", "status")
PERCEPTION_OUTPUTS: tuple[str, ...] = (
    "bev_tokens",
    "ego_query",
    "plan_queries",
    "bev_semantic",
    "agent_states",
    "agent_logits",
    "agent_queries",
)
DECODER_INPUTS: tuple[str, ...] = (
    "bev_tokens",
    "ego_query",
    "queries",
    "step",
    "route_mask",
    "noise",
)
DECODER_OUTPUTS: tuple[str, ...] = (
    "next_queries",
    "mu",
    "sigma",
    "waypoint",
    "router_weights",
    "topk_indices",
    "query",
)
REFINEMENT_INPUTS: tuple[str, ...] = ("trajectory", "bev_semantic", "agent_queries", "ego_query")
REFINEMENT_OUTPUTS: tuple[str, ...] = ("refined_trajectory",)
GRAPH_IO: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "perception": (PERCEPTION_INPUTS, PERCEPTION_OUTPUTS),
    "decoder_step": (DECODER_INPUTS, DECODER_OUTPUTS),
    "refinement": (REFINEMENT_INPUTS, REFINEMENT_OUTPUTS),
}

Precision = Literal["fp32", "int8", "bf16"]
Dim = int | str


class BundleError(ValueError):
    """A bundle that cannot be used: missing file, bad checksum or malformed manifest."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, protected_namespaces=())


class TensorSpec(_Strict):
    """One graph input or output: a static int or a symbolic name (e.g. ``"batch"``) per dim."""

    name: str = Field(min_length=1)
    shape: tuple[Dim, ...]
    dtype: str = Field(min_length=1)


class GraphSpec(_Strict):
    file: str = Field(min_length=1)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    @field_validator("file")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        if Path(value).name != value:
            raise ValueError(f"graph file must be a plain name inside the bundle, got {value!r}")
        return value

    def input(self, name: str) -> TensorSpec:
        return _find(self.inputs, name, "input")

    def output(self, name: str) -> TensorSpec:
        return _find(self.outputs, name, "output")


class Graphs(_Strict):
    perception: GraphSpec
    decoder_step: GraphSpec
    refinement: GraphSpec

    def items(self) -> list[tuple[str, GraphSpec]]:
        return [(name, getattr(self, name)) for name in GRAPH_NAMES]


class TrajectorySampling(_Strict):
    num_poses: int = Field(gt=0)
    interval_s: float = Field(gt=0)


class ExpertLayout(_Strict):
    """Private experts are routed (top-k); shared experts always run."""

    names: tuple[str, ...]
    num_private: int = Field(gt=0)
    num_shared: int = Field(ge=0)
    top_k: int = Field(gt=0)
    command_to_expert: dict[str, int]

    @model_validator(mode="after")
    def _consistent(self) -> ExpertLayout:
        if len(self.names) != self.num_private:
            raise ValueError(
                f"names has {len(self.names)} entries but num_private is {self.num_private}"
            )
        if self.top_k > self.num_private:
            raise ValueError(f"top_k {self.top_k} exceeds num_private {self.num_private}")
        missing = [c for c in DRIVING_COMMANDS if c not in self.command_to_expert]
        unknown = sorted(set(self.command_to_expert) - set(DRIVING_COMMANDS))
        if missing or unknown:
            raise ValueError(
                f"command_to_expert must map exactly the commands {list(DRIVING_COMMANDS)}; "
                f"missing {missing}, unknown {unknown}"
            )
        bad = {c: i for c, i in self.command_to_expert.items() if not 0 <= i < self.num_private}
        if bad:
            raise ValueError(f"command_to_expert points outside 0..{self.num_private - 1}: {bad}")
        return self


class PrecisionSpec(_Strict):
    """Numeric precision per graph; ``method`` says how a reduced-precision graph was made and
    ``calibration`` what an int8 graph was calibrated on."""

    perception: Precision = "fp32"
    decoder_step: Precision = "fp32"
    refinement: Precision = "fp32"
    method: str | None = None
    calibration: str | None = None


class Provenance(_Strict):
    data: str | None = None
    seed: int | None = None
    commit: str | None = None
    checkpoint: str | None = None


class Manifest(_Strict):
    """``scores``: driving scores measured at export (when a scorer ran); ``parity``: the
    largest |onnxruntime − PyTorch| per output (and the top-k agreement) measured at export."""

    format: int = MANIFEST_FORMAT
    name: str = Field(min_length=1)
    version: str = Field(min_length=1)
    created: str = Field(min_length=1)
    config: dict[str, Any] = Field(alias="model_config")
    preprocessing: dict[str, Any]
    trajectory: TrajectorySampling
    experts: ExpertLayout
    graphs: Graphs
    precision: PrecisionSpec = Field(default_factory=PrecisionSpec)
    provenance: Provenance = Field(default_factory=Provenance)
    scores: dict[str, float] | None = None
    parity: dict[str, float] | None = None

    model_config = ConfigDict(
        extra="forbid", frozen=True, protected_namespaces=(), populate_by_name=True
    )

    @field_validator("format")
    @classmethod
    def _known_format(cls, value: int) -> int:
        if value != MANIFEST_FORMAT:
            raise ValueError(
                f"unsupported manifest format {value} (this code reads {MANIFEST_FORMAT})"
            )
        return value

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json", by_alias=True), indent=2) + "\n"


def _find(specs: tuple[TensorSpec, ...], name: str, kind: str) -> TensorSpec:
    for spec in specs:
        if spec.name == name:
            return spec
    raise KeyError(f"no {kind} named {name!r}; have {[s.name for s in specs]}")


def sha256_file(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(HASH_CHUNK_BYTES), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _format_validation(error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"]) or "<root>"
        parts.append(f"{where}: {item['msg']}")
    return "; ".join(parts)


def parse_manifest(text: str, source: str = MANIFEST_FILE) -> Manifest:
    """Parse manifest JSON text; raises :class:`BundleError` naming the bad field."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BundleError(f"{source} is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise BundleError(f"{source} must hold a JSON object, got {type(data).__name__}")
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        raise BundleError(f"{source} is malformed: {_format_validation(exc)}") from exc


def bundle_digest(bundle_dir: str | Path) -> str:
    """sha256 of ``manifest.json``: it pins every graph's checksum, so it identifies the bundle."""
    return sha256_file(Path(bundle_dir) / MANIFEST_FILE)


def load_bundle_manifest(bundle_dir: str | Path, verify: bool = True) -> Manifest:
    """Read and validate ``bundle_dir/manifest.json``; with ``verify`` check every graph's sha256.

    Raises :class:`BundleError` naming the missing directory or file, the malformed field or the
    graph whose checksum does not match.
    """
    bundle = Path(bundle_dir)
    if not bundle.is_dir():
        raise BundleError(f"bundle directory {str(bundle)!r} does not exist")
    manifest_path = bundle / MANIFEST_FILE
    if not manifest_path.is_file():
        raise BundleError(f"bundle {str(bundle)!r} has no {MANIFEST_FILE}")
    manifest = parse_manifest(manifest_path.read_text(), source=str(manifest_path))
    for name, spec in manifest.graphs.items():
        path = bundle / spec.file
        if not path.is_file():
            raise BundleError(f"bundle {str(bundle)!r} lacks the {name} graph file {spec.file!r}")
        if verify:
            actual = sha256_file(path)
            if actual != spec.sha256:
                raise BundleError(
                    f"checksum mismatch for the {name} graph {spec.file!r}: manifest says "
                    f"{spec.sha256}, file has {actual} (file modified or corrupted)"
                )
    return manifest
