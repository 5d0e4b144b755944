"""Typed mirrors of the service's request/response schema.

They are kept in step with the server by ``tests/clients/test_client_http.py``, which compares
every model here with the component of the same name in the server's OpenAPI document.
"""

from __future__ import annotations

import base64
import io
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

DrivingCommand = Literal["left", "straight", "right", "unknown"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="ignore")


class EgoIn(_Model):
    velocity: tuple[float, float]
    acceleration: tuple[float, float]
    driving_command: DrivingCommand


class LidarIn(_Model):
    points: str
    num_fields: int


class OptionsIn(_Model):
    proposals: bool = False
    samples: int = 0
    seed: int | None = None
    perception: bool = False


class PlanRequest(_Model):
    ego: EgoIn
    cameras: dict[str, str]
    lidar: LidarIn
    options: OptionsIn = Field(default_factory=OptionsIn)


class Pose(_Model):
    t: float
    x: float
    y: float
    heading: float


class RoutingStep(_Model):
    step: int
    t: float
    weights: list[float]
    top_k: list[int]
    experts: list[str]


class Proposal(_Model):
    expert: str
    index: int
    trajectory: list[Pose]


class ModelInfo(_Model):
    name: str
    version: str
    digest: str


def poses_to_array(poses: list[Pose]) -> np.ndarray:
    """Poses as a float64 array [T, 3] of (x, y, heading)."""
    return np.array([[p.x, p.y, p.heading] for p in poses], dtype=np.float64).reshape(-1, 3)


class BevSemanticOut(_Model):
    """The predicted BEV semantic map: a palette PNG of class indices, forward up, left on the left."""

    png: str
    classes: list[str]
    height: int
    width: int
    pixel_size_m: float
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]

    def class_map(self) -> np.ndarray:
        """uint8 [height, width] class indices (row 0 the far edge, column 0 the left edge)."""
        from PIL import Image

        with Image.open(io.BytesIO(base64.b64decode(self.png))) as image:
            return np.asarray(image)

    def extent(self) -> tuple[float, float, float, float]:
        """``imshow`` extent in plot coordinates (−y to the right, x up): left, right, bottom, top."""
        return (-self.y_range_m[1], -self.y_range_m[0], self.x_range_m[0], self.x_range_m[1])


#: The score from which a detection query counts as a vehicle seen, in the summary, the plot
#: and :meth:`PerceptionOut.detections`. Transfuser uses 0.5 for its agent labels; the demo
#: bundle's small agent head is less confident (the example scene's two vehicles score 0.38
#: and 0.46), so the SDK shows what scores 0.25 and labels each box with its score.
DETECTION_SCORE = 0.25


class AgentOut(_Model):
    x: float
    y: float
    heading: float
    length: float
    width: float
    score: float


class PerceptionOut(_Model):
    bev_semantic: BevSemanticOut
    agents: list[AgentOut]

    def detections(self, min_score: float = DETECTION_SCORE) -> list[AgentOut]:
        """The agents scored at least ``min_score`` (default :data:`DETECTION_SCORE`)."""
        return [a for a in self.agents if a.score >= min_score]


class PlanResponse(_Model):
    request_id: str
    trajectory: list[Pose]
    initial_trajectory: list[Pose]
    uncertainty: list[Pose]
    routing: list[RoutingStep]
    proposals: list[Proposal] | None = None
    samples: list[list[Pose]] | None = None
    perception: PerceptionOut | None = None
    driving_command: DrivingCommand
    timing_ms: dict[str, float]
    model: ModelInfo

    def trajectory_array(self) -> np.ndarray:
        return poses_to_array(self.trajectory)

    def router_weights(self) -> np.ndarray:
        """[steps, experts] router weights."""
        return np.array([s.weights for s in self.routing], dtype=np.float64)


class ErrorDetail(_Model):
    code: str
    message: str
    request_id: str | None


class ErrorResponse(_Model):
    error: ErrorDetail


class HealthResponse(_Model):
    status: str


class ExpertsResponse(_Model):
    """Expert layout and routing diagnostics since the service started (fields as served)."""

    model_config = ConfigDict(extra="allow")


def as_dict(model: BaseModel) -> dict[str, Any]:
    return model.model_dump(mode="json", exclude_none=True)
