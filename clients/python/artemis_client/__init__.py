"""Python SDK for the ARTEMIS planner service: typed sync/async clients, request builders, CLI."""

from artemis_client.builders import (
    PlanRequestBuilder,
    TokenNotFoundError,
    request_from_folder,
    request_from_scene,
)
from artemis_client.client import ArtemisClient, AsyncArtemisClient
from artemis_client.errors import (
    ArtemisError,
    AuthenticationError,
    BadRequestError,
    ConnectionFailedError,
    InternalServerError,
    OverloadedError,
    PayloadTooLargeError,
    TimeoutError,
)
from artemis_client.models import ExpertsResponse, PerceptionOut, PlanResponse

__all__ = [
    "ArtemisClient",
    "ArtemisError",
    "AsyncArtemisClient",
    "AuthenticationError",
    "BadRequestError",
    "ConnectionFailedError",
    "ExpertsResponse",
    "InternalServerError",
    "OverloadedError",
    "PayloadTooLargeError",
    "PerceptionOut",
    "PlanRequestBuilder",
    "PlanResponse",
    "TimeoutError",
    "TokenNotFoundError",
    "request_from_folder",
    "request_from_scene",
]
__version__ = "0.1.0"
