"""Request and response models of the HTTP contract (docs/service.md "The /plan contract").

Structural checks (types, finite numbers, the driving command, option ranges) are pydantic's;
checks that need the bundle (camera names, LiDAR size, image content) run in ``decode``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

DrivingCommand = Literal["left", "straight", "right", "unknown"]

MAX_LIDAR_FIELDS = 64
MAX_SEED = 2**63 - 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class EgoIn(_Strict):
    """Current ego state in the ego frame (rear axle; x forward, y left)."""

    velocity: tuple[float, float] = Field(description="[vx, vy] in m/s")
    acceleration: tuple[float, float] = Field(description="[ax, ay] in m/s²")
    driving_command: DrivingCommand


class LidarIn(_Strict):
    """Point cloud as base64 little-endian float32, row-major N×C, x y z first."""

    points: str = Field(description="base64 of N×num_fields little-endian float32")
    num_fields: int = Field(ge=3, le=MAX_LIDAR_FIELDS)


class OptionsIn(_Strict):
    proposals: bool = Field(default=False, description="one trajectory per private expert")
    samples: int = Field(default=0, ge=0, description="stochastic trajectories to draw")
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    perception: bool = Field(
        default=False,
        description="also answer what the model saw: its BEV semantic map (a palette PNG of "
        "class indices) and its detected agents (boxes in the ego frame with scores)",
    )


class PlanRequest(_Strict):
    ego: EgoIn
    cameras: dict[str, str] = Field(description="camera name → base64 JPEG/PNG")
    lidar: LidarIn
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
        "is the far edge (x = x_range_m[1]), column 0 the left edge (y = y_range_m[1])"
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
    message: str
    request_id: str | None


class ErrorResponse(BaseModel):
    error: ErrorDetail


class HealthResponse(BaseModel):
    status: str
