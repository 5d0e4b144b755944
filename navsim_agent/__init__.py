"""ARTEMIS as a NAVSIM agent: ``artemis.navsim_agent.ArtemisAgent`` for the official devkit.

Two modes, one per constructor argument: ``bundle=DIR`` plans in-process on onnxruntime through
the service's own runtime, ``url=http://…`` asks a running ``artemis serve`` through the SDK.
Only :mod:`artemis.navsim_agent.agent` imports navsim and nuplan; :mod:`.inputs` and
:mod:`.backends` are plain numpy, so the rest of the project never needs the devkit. The hydra
config of the agent is ``config/agent/artemis_agent.yaml`` (search path
``pkg://artemis.navsim_agent.config``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["ArtemisAgent"]


def __getattr__(name: str) -> Any:
    # Lazy, so that ``import artemis.navsim_agent.inputs`` works without the devkit while hydra's
    # ``_target_: artemis.navsim_agent.ArtemisAgent`` still resolves.
    if name == "ArtemisAgent":
        from artemis.navsim_agent.agent import ArtemisAgent

        return ArtemisAgent
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
