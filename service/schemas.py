"""Request and response models of the HTTP contract (docs/service.md "The /plan contract").

The request models are strict: a wrong JSON type is a 422 (no ``"8"`` for a number, no ``1``
for a boolean, no ``6.0`` for an integer), numbers must be finite and the ego state lies
within physical bounds (``minimum``/``maximum`` in the schema). Checks that need the bundle
(camera names, LiDAR size, image content) run in ``decode``; the OpenAPI document states
them too (``service/openapi.py``).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from artemis.service.settings import EGO_MAX_ACCEL_MPS2, EGO_MAX_SPEED_MPS, MAX_ERROR_MESSAGE_CHARS

DrivingCommand = Literal["left", "straight", "right", "unknown"]

MIN_LIDAR_FIELDS = 3
MAX_LIDAR_FIELDS = 64
MAX_SEED = 2**63 - 1
# Standard base64 with padding, as ``base64.b64decode(validate=True)`` accepts it (non-empty).
BASE64_PATTERN = r"^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{4}|[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)$"
IMAGE_MEDIA_TYPES = ("image/jpeg", "image/png")

Speed = Annotated[float, Field(ge=-EGO_MAX_SPEED_MPS, le=EGO_MAX_SPEED_MPS)]
Accel = Annotated[float, Field(ge=-EGO_MAX_ACCEL_MPS2, le=EGO_MAX_ACCEL_MPS2)]
CameraImage = Annotated[
    str,
    Field(
        description="base64 (standard alphabet, padded) of a JPEG or PNG file",
        json_schema_extra={
            "contentEncoding": "base64",
            "pattern": BASE64_PATTERN,
            "anyOf": [{"contentMediaType": media} for media in IMAGE_MEDIA_TYPES],
        },
    ),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class EgoIn(_Strict):
    """Current ego state in the ego frame (rear axle; x forward, y left)."""

    velocity: list[Speed] = Field(
        min_length=2,
        max_length=2,
        description=f"[vx, vy] in m/s, each within ±{EGO_MAX_SPEED_MPS:g}",
    )
    acceleration: list[Accel] = Field(
        min_length=2,
        max_length=2,
        description=f"[ax, ay] in m/s², each within ±{EGO_MAX_ACCEL_MPS2:g}",
    )
    driving_command: DrivingCommand


class LidarIn(_Strict):
    """Point cloud as base64 little-endian float32, row-major N×C, x y z first."""

    points: str = Field(
        description=(
            "base64 of N×num_fields little-endian float32 (N×num_fields×4 bytes, all finite; "
            "N up to the service's point limit)"
        ),
        json_schema_extra={
            "contentEncoding": "base64",
            "contentMediaType": "application/octet-stream",
            "pattern": BASE64_PATTERN,
        },
    )
    num_fields: int = Field(
        ge=MIN_LIDAR_FIELDS,
        le=MAX_LIDAR_FIELDS,
        description="values per point (x y z first); an integer literal (6, not 6.0)",
    )


class OptionsIn(_Strict):
    proposals: bool = Field(default=False, description="one trajectory per private expert")
    samples: int = Field(
        default=0, ge=0, description="stochastic trajectories to draw (up to the service's limit)"
    )
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED, description="seed of the samples")
    perception: bool = Field(
        default=False,
        description="also answer what the model saw: its BEV semantic map (a palette PNG of "
        "class indices) and its detected agents (boxes in the ego frame with scores)",
    )


class PlanRequest(_Strict):
    ego: EgoIn
    cameras: dict[str, CameraImage] = Field(
        description="camera name → base64 JPEG/PNG; exactly the bundle's cameras, all one size"
    )
    lidar: LidarIn
    options: OptionsIn = Field(default_factory=OptionsIn)


class BinaryPart(_Strict):
    """A part of a binary ``/plan`` body: its length in the binary section."""

    binary_data_size: int = Field(ge=1, description="bytes of this part in the binary section")


class LidarBinaryIn(_Strict):
    """The LiDAR of a binary ``/plan`` body: N×num_fields little-endian float32, raw."""

    num_fields: int = Field(
        ge=MIN_LIDAR_FIELDS,
        le=MAX_LIDAR_FIELDS,
        description="values per point (x y z first); an integer literal (6, not 6.0)",
    )
    binary_data_size: int = Field(
        ge=1, description="bytes of the points in the binary section (N×num_fields×4)"
    )


class PlanBinaryHeader(_Strict):
    """The JSON header of a binary ``/plan`` body (``application/octet-stream``).

    The body is this header (``Inference-Header-Content-Length`` bytes of JSON) followed by
    the raw parts it announces, without padding: each camera's JPEG/PNG file in the order of
    ``cameras``, then the LiDAR points; the ``binary_data_size`` values add up to the rest of
    the body (the OIP/Triton binary tensor extension's framing)."""

    ego: EgoIn
    cameras: dict[str, BinaryPart] = Field(
        description="camera name → its part (a JPEG/PNG file); exactly the bundle's cameras"
    )
    lidar: LidarBinaryIn
    options: OptionsIn = Field(default_factory=OptionsIn)


class Pose(BaseModel):
    t: float
    x: float
    y: float
    heading: float


class RoutingStep(BaseModel):
    step: int
    t: float
    weights: list[float] = Field(description="router weight of every private expert")
    top_k: list[int] = Field(description="indices of the selected private experts")
    experts: list[str] = Field(description="names of the selected private experts")


class Proposal(BaseModel):
    expert: str
    index: int
    trajectory: list[Pose]


class ModelInfo(BaseModel):
    name: str
    version: str
    digest: str = Field(description="sha256 of the bundle's manifest.json (it pins every graph)")


class BevSemanticOut(BaseModel):
    """The predicted BEV semantic map as a picture: forward up, the ego's left on the left."""

    png: str = Field(
        description="base64 PNG, 8-bit palette: each pixel's value is its class index; row 0 "
        "is the far edge (x = x_range_m[1]), column 0 the left edge (y = y_range_m[1])",
        json_schema_extra={"contentEncoding": "base64", "contentMediaType": "image/png"},
    )
    classes: list[str] = Field(description="class name of each pixel value")
    height: int = Field(description="rows (along x)")
    width: int = Field(description="columns (along y)")
    pixel_size_m: float
    x_range_m: tuple[float, float] = Field(description="x of the bottom and top edges (m)")
    y_range_m: tuple[float, float] = Field(description="y of the right and left edges (m)")


class AgentOut(BaseModel):
    """One detection query's box in the current ego frame (x forward, y left); lengths to
    1 mm, the heading and the score to 1e-4."""

    x: float
    y: float
    heading: float = Field(description="rad, counter-clockwise from x")
    length: float
    width: float
    score: float = Field(description="sigmoid of the query's logit: how sure a vehicle is there")


class PerceptionOut(BaseModel):
    """What the model saw (``options.perception``)."""

    bev_semantic: BevSemanticOut
    agents: list[AgentOut] = Field(description="every detection query, highest score first")


class PlanResponse(BaseModel):
    request_id: str
    trajectory: list[Pose]
    initial_trajectory: list[Pose] = Field(description="before refinement")
    uncertainty: list[Pose] = Field(description="σ of x, y, heading per waypoint")
    routing: list[RoutingStep]
    proposals: list[Proposal] | None = None
    samples: list[list[Pose]] | None = None
    perception: PerceptionOut | None = None
    driving_command: DrivingCommand
    timing_ms: dict[str, float]
    model: ModelInfo


class ErrorDetail(BaseModel):
    code: str
    message: str = Field(max_length=MAX_ERROR_MESSAGE_CHARS, description="starts with the field")
    request_id: str | None


class ErrorResponse(BaseModel):
    error: ErrorDetail


class HealthResponse(BaseModel):
    status: str
