"""``ArtemisAgent``: navsim's ``AbstractAgent`` over an ARTEMIS bundle or a running service.

The one module of the project that imports navsim and nuplan. With hydra::

    run_pdm_score_one_stage.py \\
        'hydra.searchpath=[pkg://navsim.planning.script.config.common,pkg://artemis.navsim_agent.config]' \\
        agent=artemis_agent agent.bundle=/path/to/bundle        # or agent.url=http://host:8000

Exactly one of ``bundle`` and ``url`` is given. The agent asks for the current frame's cameras
and LiDAR only (``get_sensor_config``), needs no scene (``requires_scene=False``, as the
leaderboard's ``run_create_submission_pickle.py`` demands), and loads the bundle or checks the
service in ``initialize``, as navsim loads weights there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from artemis.navsim_agent.backends import Backend, BundleBackend, ServiceBackend
from artemis.navsim_agent.inputs import CURRENT_FRAME, frame_inputs

try:
    from navsim.agents.abstract_agent import AbstractAgent
    from navsim.common.dataclasses import AgentInput, SensorConfig, Trajectory
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
except ImportError as exc:  # the devkit is an optional integration target
    raise ImportError(
        f"artemis.navsim_agent.agent needs the NAVSIM devkit (navsim and nuplan-devkit), "
        f"which is not importable here: {exc}. Install this package into the Python "
        "environment that runs navsim (see docs/training-on-navsim.md)."
    ) from exc

SENSOR_NAMES = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")


def default_sampling() -> TrajectorySampling:
    """NAVSIM's: 8 poses at 0.5 s."""
    return TrajectorySampling(time_horizon=4, interval_length=0.5)


class ArtemisAgent(AbstractAgent):
    """ARTEMIS in the official NAVSIM pipeline (``bundle`` in-process, or ``url`` served).

    ``api_key``, ``timeout_s`` and ``image_format`` (PNG: lossless; JPEG: smaller) apply to the
    service; ``threads``, ``provider`` and ``precision`` to the bundle's onnxruntime sessions.
    """

    def __init__(
        self,
        trajectory_sampling: TrajectorySampling | None = None,
        bundle: str | None = None,
        url: str | None = None,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        image_format: str = "PNG",
        threads: int | None = None,
        provider: str = "auto",
        precision: str = "auto",
    ) -> None:
        super().__init__(trajectory_sampling or default_sampling(), requires_scene=False)
        if (bundle is None) == (url is None):
            raise ValueError(
                "ArtemisAgent needs exactly one of bundle (agent.bundle=DIR, in-process) and "
                f"url (agent.url=http://host:port, a running artemis serve); got bundle={bundle!r}, "
                f"url={url!r}"
            )
        if bundle is not None and not (Path(bundle) / "manifest.json").is_file():
            raise FileNotFoundError(f"agent.bundle={bundle}: no manifest.json there")
        self._bundle = bundle
        self._url = url
        self._service_options = {
            "api_key": api_key,
            "timeout_s": timeout_s,
            "image_format": image_format,
        }
        self._runtime_options = {"threads": threads, "provider": provider, "precision": precision}
        self._backend: Backend | None = None

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        """Open the bundle's sessions (or wait for the service), then check the sampling."""
        if self._backend is not None:
            return
        if self._bundle is not None:
            backend: Backend = BundleBackend(self._bundle, **self._runtime_options)
        else:
            backend = ServiceBackend(self._url, **self._service_options)
        sampling = self._trajectory_sampling
        if backend.num_poses != sampling.num_poses or not np.isclose(
            backend.interval_s, sampling.interval_length
        ):
            backend.close()
            raise ValueError(
                f"the model plans {backend.num_poses} poses at {backend.interval_s} s, the agent's "
                f"trajectory_sampling asks for {sampling.num_poses} at {sampling.interval_length} s"
            )
        self._backend = backend

    def get_sensor_config(self) -> SensorConfig:
        """The three front cameras (or the bundle's) and the LiDAR, current frame only."""
        cameras = (
            BundleBackend.cameras_of(self._bundle)
            if self._bundle
            else ServiceBackend.request_cameras()
        )
        wanted = {name.lower() for name in cameras}
        frames = [CURRENT_FRAME]
        return SensorConfig(
            **{name: frames if name in wanted else False for name in SENSOR_NAMES},
            lidar_pc=frames,
        )

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        if self._backend is None:
            self.initialize()
        frame = frame_inputs(agent_input, self._backend.cameras)
        poses = self._backend.plan(frame)
        return Trajectory(poses, self._trajectory_sampling)
