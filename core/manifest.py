"""The bundle manifest: what ``artemis export`` writes and the service loads (docs/export.md).

A bundle is a directory holding ``manifest.json`` plus the ONNX graphs it names. Its
``layout`` says which: ``sparse-moe`` (ARTEMIS) has perception, the BEV keys/values, the step
encoder and router, one graph per expert, the step head and the refinement; ``transfuser``
(the Transfuser-style baseline, ``planner.kind="transfuser"``) has perception and one
``trajectory`` graph, and its one planning head is the layout's single expert. The manifest
is the single description of the bundle: model config, preprocessing parameters, trajectory
sampling, expert layout, every graph's file, sha256 and I/O signature, the precision of each
graph group, the preferred execution provider per group and the provenance.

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
MANIFEST_FORMAT = 3
HASH_CHUNK_BYTES = 1 << 20

# Format 2 splits the decoder step so the service runs only the experts a row needs (sparse
# MoE): the step encoder and router, one graph per expert, the Gaussian head, and the BEV keys
# and values of every expert layer computed once per plan. Format 3 moves the refinement's
# semantic features F_sem (a function of the BEV semantic map alone) into perception, so they
# are computed once per plan, not once per refined trajectory. The fixed graphs and their I/O
# names (the exporter writes them, the runtime drives them); every expert graph has EXPERT_IO.
GRAPH_NAMES: tuple[str, ...] = ("perception", "bev_kv", "step_encoder", "step_head", "refinement")
PERCEPTION_INPUTS: tuple[str, ...] = ("camera", "lidar", "status")
PERCEPTION_OUTPUTS: tuple[str, ...] = (
    "bev_tokens",
    "ego_query",
    "plan_queries",
    "bev_semantic",
    "agent_states",
    "agent_logits",
    "agent_queries",
    "semantic_features",
)
BEV_KV_IO: tuple[tuple[str, ...], tuple[str, ...]] = (("bev_tokens",), ("bev_keys", "bev_values"))
STEP_ENCODER_IO: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("filled_queries", "ego_query", "step"),
    ("context", "router_logits"),
)
STEP_HEAD_IO: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("query", "noise"),
    ("mu", "sigma", "waypoint", "stored_query"),
)
EXPERT_IO: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("context", "bev_keys", "bev_values"),
    ("expert_output",),
)
REFINEMENT_INPUTS: tuple[str, ...] = (
    "trajectory",
    "semantic_features",
    "agent_queries",
    "ego_query",
)
REFINEMENT_OUTPUTS: tuple[str, ...] = ("refined_trajectory",)
GRAPH_IO: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "perception": (PERCEPTION_INPUTS, PERCEPTION_OUTPUTS),
    "bev_kv": BEV_KV_IO,
    "step_encoder": STEP_ENCODER_IO,
    "step_head": STEP_HEAD_IO,
    "refinement": (REFINEMENT_INPUTS, REFINEMENT_OUTPUTS),
}
# The Transfuser-style layout: perception without the ARTEMIS planner's query buffer and the
# refinement's semantic features, then one graph from the BEV tokens and the ego-status token
# to all poses at once.
Layout = Literal["sparse-moe", "transfuser"]
TRANSFUSER_PERCEPTION_OUTPUTS: tuple[str, ...] = tuple(
    name for name in PERCEPTION_OUTPUTS if name not in ("plan_queries", "semantic_features")
)
TRAJECTORY_IO: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("bev_tokens", "ego_query"),
    ("trajectory",),
)
TRANSFUSER_GRAPH_IO: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "perception": (PERCEPTION_INPUTS, TRANSFUSER_PERCEPTION_OUTPUTS),
    "trajectory": TRAJECTORY_IO,
}
LAYOUT_GRAPHS: dict[str, tuple[str, ...]] = {
    "sparse-moe": GRAPH_NAMES,
    "transfuser": tuple(TRANSFUSER_GRAPH_IO),
}
TRANSFUSER_EXPERT = "transfuser"
# The precision / execution / thread groups of the graphs (see graph_group).
GRAPH_GROUPS: tuple[str, ...] = ("perception", "decoder", "refinement")


def graph_group(graph: str) -> str:
    """``perception``: the graphs run once per plan on the sensors (perception and the BEV
    keys/values, both of static shape); ``refinement``; every step graph is ``decoder``."""
    if graph in ("perception", "bev_kv"):
        return "perception"
    return "refinement" if graph == "refinement" else "decoder"


def graph_io(graph: str, layout: Layout = "sparse-moe") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The I/O names of a fixed graph of ``layout``, or :data:`EXPERT_IO` for an expert graph."""
    if layout == "transfuser":
        return TRANSFUSER_GRAPH_IO[graph]
    return GRAPH_IO.get(graph, EXPERT_IO)


Precision = Literal["fp32", "int8", "bf16"]
Dim = int | str


def check_format(value: Any) -> int:
    """The manifest format this code reads; an older one gets what to do about it."""
    if value == 1:
        raise ValueError(
            "manifest format 1 (one dense decoder_step graph) is no longer served; re-export "
            "the checkpoint with `artemis export` for format 2 (sparse experts, BEV keys and "
            "values once per plan)"
        )
    if value == 2:
        raise ValueError(
            "manifest format 2 (the refinement graph computes the semantic features of every "
            "trajectory itself) is no longer served; re-export the checkpoint with "
            "`artemis export` for format 3 (semantic features once per plan, in perception)"
        )
    if value != MANIFEST_FORMAT:
        raise ValueError(
            f"unsupported manifest format {value!r} (this code reads {MANIFEST_FORMAT})"
        )
    return value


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
    """The fixed graphs of the layout (:data:`LAYOUT_GRAPHS`), and ``experts``: one graph per
    expert name (private, then shared) in the sparse layout, none in the Transfuser one."""

    perception: GraphSpec
    bev_kv: GraphSpec | None = None
    step_encoder: GraphSpec | None = None
    step_head: GraphSpec | None = None
    refinement: GraphSpec | None = None
    trajectory: GraphSpec | None = None
    experts: dict[str, GraphSpec] = Field(default_factory=dict)

    def fixed(self) -> tuple[str, ...]:
        """The names of the fixed graphs present."""
        names = (*GRAPH_NAMES, "trajectory")
        return tuple(name for name in names if getattr(self, name) is not None)

    def items(self) -> list[tuple[str, GraphSpec]]:
        """Every graph: the fixed ones by role, then the experts by name."""
        return [(name, getattr(self, name)) for name in self.fixed()] + list(self.experts.items())


class TrajectorySampling(_Strict):
    num_poses: int = Field(gt=0)
    interval_s: float = Field(gt=0)


class ExpertLayout(_Strict):
    """Private experts are routed (top-k); shared experts always run.

    ``names`` are the private experts in router order, ``shared_names`` the shared ones;
    ``names + shared_names`` is also the expert axis of ``bev_kv``'s outputs.
    """

    names: tuple[str, ...]
    shared_names: tuple[str, ...]
    num_private: int = Field(gt=0)
    num_shared: int = Field(ge=0)
    top_k: int = Field(gt=0)
    command_to_expert: dict[str, int]

    @property
    def all_names(self) -> tuple[str, ...]:
        """Private then shared: the order of the expert axis of the BEV keys and values."""
        return self.names + self.shared_names

    @model_validator(mode="after")
    def _consistent(self) -> ExpertLayout:
        if len(self.names) != self.num_private:
            raise ValueError(
                f"names has {len(self.names)} entries but num_private is {self.num_private}"
            )
        if len(self.shared_names) != self.num_shared:
            raise ValueError(
                f"shared_names has {len(self.shared_names)} entries but num_shared is "
                f"{self.num_shared}"
            )
        if len(set(self.all_names)) != len(self.all_names):
            raise ValueError(f"expert names repeat: {list(self.all_names)}")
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
    """Numeric precision of the stored graphs: ``perception`` that graph, ``decoder`` the
    expert graphs (the step encoder, head and BEV keys/values stay fp32), ``refinement`` that
    graph; ``method`` says how a reduced-precision graph was made and ``calibration`` what an
    int8 graph was calibrated on. ``decoder_weight_bits`` is the range of an int8 decoder's
    weights: 7 (what the exporter writes, safe on every x86 CPU) or 8; None (an fp32 decoder,
    or an int8 one exported before it was recorded: those used all 8 bits)."""

    perception: Precision = "fp32"
    decoder: Precision = "fp32"
    refinement: Precision = "fp32"
    method: str | None = None
    calibration: str | None = None
    decoder_weight_bits: Literal[7, 8] | None = None

    @property
    def full_range_int8_decoder(self) -> bool:
        """An int8 decoder whose weights use all 8 bits (they saturate without VNNI)."""
        return self.decoder == "int8" and (self.decoder_weight_bits or 8) == 8


Provider = Literal["cpu", "openvino"]
InferencePrecision = Literal["fp32", "bf16"]


class ExecutionSpec(_Strict):
    """How one graph group runs when the service may choose (``--provider auto``).

    ``provider``: onnxruntime's CPU execution provider or the OpenVINO one; ``precision``:
    OpenVINO's inference precision hint (bf16 runs on AMX / AVX512-BF16; the CPU provider
    always computes in fp32). A plan the machine cannot run falls back to cpu/fp32, logged.
    """

    provider: Provider = "cpu"
    precision: InferencePrecision = "fp32"

    @model_validator(mode="after")
    def _cpu_is_fp32(self) -> ExecutionSpec:
        if self.provider == "cpu" and self.precision != "fp32":
            raise ValueError("the CPU execution provider computes in fp32 only")
        return self


class ExecutionPlan(_Strict):
    """The preferred :class:`ExecutionSpec` per graph group, chosen and measured at export."""

    perception: ExecutionSpec = Field(default_factory=ExecutionSpec)
    decoder: ExecutionSpec = Field(default_factory=ExecutionSpec)
    refinement: ExecutionSpec = Field(default_factory=ExecutionSpec)

    def for_graph(self, graph: str) -> ExecutionSpec:
        return getattr(self, graph_group(graph))


class Provenance(_Strict):
    data: str | None = None
    seed: int | None = None
    commit: str | None = None
    checkpoint: str | None = None


class Manifest(_Strict):
    """``scores``: driving scores measured at export (when a scorer ran); ``parity``: the
    largest |onnxruntime − PyTorch| per output (and the top-k agreement) measured at export."""

    format: int = MANIFEST_FORMAT
    layout: Layout = "sparse-moe"
    name: str = Field(min_length=1)
    version: str = Field(min_length=1)
    created: str = Field(min_length=1)
    config: dict[str, Any] = Field(alias="model_config")
    preprocessing: dict[str, Any]
    trajectory: TrajectorySampling
    experts: ExpertLayout
    graphs: Graphs
    precision: PrecisionSpec = Field(default_factory=PrecisionSpec)
    execution: ExecutionPlan = Field(default_factory=ExecutionPlan)
    provenance: Provenance = Field(default_factory=Provenance)
    scores: dict[str, float] | None = None
    parity: dict[str, float] | None = None

    model_config = ConfigDict(
        extra="forbid", frozen=True, protected_namespaces=(), populate_by_name=True
    )

    @field_validator("format")
    @classmethod
    def _known_format(cls, value: int) -> int:
        return check_format(value)

    @model_validator(mode="after")
    def _one_graph_per_expert(self) -> Manifest:
        wanted, present = LAYOUT_GRAPHS[self.layout], self.graphs.fixed()
        if set(wanted) != set(present):
            raise ValueError(
                f"graphs of the {self.layout} layout must be {list(wanted)}; missing "
                f"{sorted(set(wanted) - set(present))}, unknown {sorted(set(present) - set(wanted))}"
            )
        if self.layout == "transfuser":
            if self.experts.all_names != (TRANSFUSER_EXPERT,) or self.graphs.experts:
                raise ValueError(
                    f"the transfuser layout has the one expert {TRANSFUSER_EXPERT!r} (its "
                    "trajectory graph) and no expert graphs"
                )
            return self
        expected, actual = set(self.experts.all_names), set(self.graphs.experts)
        if expected != actual:
            raise ValueError(
                f"graphs.experts must have one graph per expert {sorted(expected)}; "
                f"missing {sorted(expected - actual)}, unknown {sorted(actual - expected)}"
            )
        return self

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
        check_format(data.get("format", MANIFEST_FORMAT))
    except ValueError as exc:
        raise BundleError(f"{source}: {exc}") from None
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
    if bundle.exists() and not bundle.is_dir():
        raise BundleError(
            f"{str(bundle)!r} is a file: a bundle is a folder with {MANIFEST_FILE} and its graphs "
            "(artemis export writes one)"
        )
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
