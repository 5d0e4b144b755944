"""Where the agent's plan comes from: a bundle in-process, or a running service (no navsim import).

Both take :class:`~artemis.navsim_agent.inputs.FrameInputs` and return the plan as float32
``[num_poses, 3]`` (x, y, heading in the current ego frame), so the agent is the same either way.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from artemis.core import features
from artemis.navsim_agent.inputs import FrameInputs


class Backend(Protocol):
    cameras: Sequence[str]
    num_poses: int
    interval_s: float

    def plan(self, frame: FrameInputs) -> np.ndarray: ...

    def close(self) -> None: ...


class BundleBackend:
    """The bundle on onnxruntime through :class:`~artemis.service.runtime.PlannerRuntime`, with
    the features of :mod:`artemis.core.features`: exactly what ``artemis eval --bundle`` and the
    service run. ``threads``, ``provider`` and ``precision`` are the runtime's own options."""

    def __init__(
        self,
        bundle: str | Path,
        threads: int | None = None,
        provider: str = "auto",
        precision: str = "auto",
    ) -> None:
        from artemis.service.runtime import PlannerRuntime

        self.runtime = PlannerRuntime(
            bundle, intra_op_threads=threads, provider=provider, precision=precision
        )
        self.config = self.runtime.feature_config
        self.cameras = tuple(self.config.camera.cameras)
        self.num_poses = self.runtime.manifest.trajectory.num_poses
        self.interval_s = self.runtime.manifest.trajectory.interval_s

    @staticmethod
    def cameras_of(bundle: str | Path) -> tuple[str, ...]:
        """The cameras a bundle's features use, read from its manifest (no session opened)."""
        from artemis.core.config import FeatureConfig
        from artemis.core.manifest import load_bundle_manifest

        manifest = load_bundle_manifest(Path(bundle), verify=False)
        return tuple(FeatureConfig.from_dict(manifest.preprocessing).camera.cameras)

    def plan(self, frame: FrameInputs) -> np.ndarray:
        # AgentInput holds decoded full-size pixels: reduced as the JPEGs of the training cache
        # were decoded (draft), so the features are the ones the model was trained on.
        images = features.pixel_arrays(frame.images, self.config.camera)
        camera = features.stitch_cameras(images, self.config.camera)
        lidar = features.lidar_bev(frame.points, self.config.lidar)
        status = features.ego_status(frame.velocity, frame.acceleration, frame.command)
        result = self.runtime.plan(camera[None], lidar[None], status[None])
        return np.asarray(result.trajectory[0], dtype=np.float32)

    def close(self) -> None:
        """Sessions are freed with the runtime."""


class ServiceBackend:
    """``POST /plan`` of a running ``artemis serve`` through the SDK.

    Cameras go as PNG by default: lossless, so the served plan is the in-process one (to
    float rounding); ``image_format="JPEG"`` sends a tenth of the bytes and moves the plan a
    little. The service is waited for up to ``ready_wait_s`` at start.
    """

    @staticmethod
    def request_cameras() -> tuple[str, ...]:
        """The cameras of the service's ``/plan`` contract, as the SDK sends them."""
        from artemis_client.builders import CAMERAS

        return CAMERAS

    def __init__(
        self,
        url: str,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        image_format: str = "PNG",
        ready_wait_s: float = 60.0,
    ) -> None:
        from artemis_client import ArtemisClient

        self.cameras = self.request_cameras()
        self.client = ArtemisClient(url, api_key=api_key, timeout_s=timeout_s)
        self.url = url
        self.image_format = image_format.upper()
        try:
            self.client.ready(wait=ready_wait_s)
            model = self.client.model()
        except BaseException:
            self.client.close()
            raise
        trajectory = model.get("trajectory", {})
        self.num_poses = int(trajectory.get("num_poses", 0))
        self.interval_s = float(trajectory.get("interval_s", 0.0))

    def plan(self, frame: FrameInputs) -> np.ndarray:
        from artemis_client import PlanRequestBuilder

        builder = PlanRequestBuilder().ego(frame.velocity, frame.acceleration, frame.command)
        builder.cameras({name: frame.images[name] for name in self.cameras}, self.image_format)
        builder.lidar(frame.points)
        response = self.client.plan(builder.build())
        return np.asarray(response.trajectory_array(), dtype=np.float32)

    def close(self) -> None:
        self.client.close()
