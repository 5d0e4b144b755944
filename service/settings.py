"""Service settings: defaults, then ``ARTEMIS_*`` environment variables, then CLI flags.

Every knob of the service lives here so that tests, the CLI and the container agree on one
set of names. Defaults are chosen for one CPU container serving one bundle.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from artemis.service.execution import PRECISION_CHOICES, PROVIDER_CHOICES

MIB = 1024 * 1024
REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_BUNDLE_RELATIVE = Path("bundles") / "artemis-demo"
DEMO_BUNDLE_ENV = "ARTEMIS_DEMO_BUNDLE"

# The contract's physical bounds of the ego state (schema minimum/maximum, enforced as 422).
EGO_MAX_SPEED_MPS = 100.0
EGO_MAX_ACCEL_MPS2 = 50.0
# Error bodies stay small whatever the input: messages are cut, name lists capped.
MAX_ERROR_MESSAGE_CHARS = 1024
MAX_ERROR_NAMES = 5
MAX_ERROR_NAME_CHARS = 40
MAX_ERROR_ITEMS = 5


@dataclass(frozen=True)
class ServiceSettings:
    """All service settings.

    ``workers`` is the number of concurrent ``runtime.plan`` calls; ``threads`` the intra-op
    threads of each (None: available CPUs ÷ workers, so runs × threads ≤ cores as ORT's
    maintainers advise). ``queue_size`` requests may wait beyond the running ones; more are
    refused at once with 503 and ``Retry-After``. ``batch_max`` > 1 turns on micro-batching
    of compatible concurrent requests (see ``bench/bench_service.py``); it is off by default
    because it only pays under concurrent load (measured in ``bench/results/service.json``).
    ``max_points`` caps LiDAR points below the bundle's own ``lidar.max_points`` (None: the
    bundle's limit). ``threads=None`` also lets warm-up time 1 thread against the CPU share
    and keep the faster. ``provider`` (auto / cpu / openvino) and ``precision`` (auto / fp32 /
    bf16) choose the execution provider of every graph; ``auto`` takes the bundle's execution
    plan where this machine can run it (``artemis.service.execution``).
    ``expert_parallelism``: how many experts of a decoder step run at once (each on its own
    thread); None lets warm-up time one at a time against all the blocks of a step at once
    and keep the faster, when a single run has the machine (``workers`` 1, no batching).
    """

    bundle: Path | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    threads: int | None = None
    workers: int = 1
    queue_size: int = 8
    api_key: str | None = None
    max_body_bytes: int = 32 * MIB
    max_samples: int = 32
    max_image_pixels: int = 4096 * 4096
    max_points: int | None = None
    batch_max: int = 1
    batch_wait_ms: float = 2.0
    shutdown_grace_s: float = 30.0
    read_timeout_s: float = 15.0
    retry_after_s: int = 1
    warmup_runs: int = 1
    log_level: str = "info"
    provider: str = "auto"
    precision: str = "auto"
    expert_parallelism: int | None = None

    def __post_init__(self) -> None:
        checks = {
            "port": 0 <= self.port <= 65535,
            "threads": self.threads is None or self.threads >= 1,
            "workers": self.workers >= 1,
            "queue_size": self.queue_size >= 0,
            "max_body_bytes": self.max_body_bytes >= 1,
            "max_samples": self.max_samples >= 0,
            "max_image_pixels": self.max_image_pixels >= 1,
            "max_points": self.max_points is None or self.max_points >= 1,
            "batch_max": self.batch_max >= 1,
            "batch_wait_ms": self.batch_wait_ms >= 0,
            "shutdown_grace_s": self.shutdown_grace_s >= 0,
            "read_timeout_s": self.read_timeout_s > 0,
            "retry_after_s": self.retry_after_s >= 1,
            "warmup_runs": self.warmup_runs >= 0,
            "provider": self.provider in PROVIDER_CHOICES,
            "precision": self.precision in PRECISION_CHOICES,
            "expert_parallelism": self.expert_parallelism is None or self.expert_parallelism >= 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{name}={getattr(self, name)!r}" for name in bad)
            raise ValueError(f"invalid service setting(s): {values}")

    @property
    def bundle_dir(self) -> Path:
        """The bundle to serve: the configured one, else the shipped demo bundle."""
        return self.bundle if self.bundle is not None else default_bundle_dir()

    def with_overrides(self, **changes: Any) -> ServiceSettings:
        """A copy with the non-None ``changes`` applied (CLI flags left unset keep the value)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


ENV_NAMES: dict[str, str] = {
    "bundle": "ARTEMIS_BUNDLE",
    "host": "ARTEMIS_HOST",
    "port": "ARTEMIS_PORT",
    "threads": "ARTEMIS_THREADS",
    "workers": "ARTEMIS_WORKERS",
    "queue_size": "ARTEMIS_QUEUE_SIZE",
    "api_key": "ARTEMIS_API_KEY",
    "max_body_bytes": "ARTEMIS_MAX_BODY_BYTES",
    "max_samples": "ARTEMIS_MAX_SAMPLES",
    "max_image_pixels": "ARTEMIS_MAX_IMAGE_PIXELS",
    "max_points": "ARTEMIS_MAX_POINTS",
    "batch_max": "ARTEMIS_BATCH_MAX",
    "batch_wait_ms": "ARTEMIS_BATCH_WAIT_MS",
    "shutdown_grace_s": "ARTEMIS_SHUTDOWN_GRACE_S",
    "read_timeout_s": "ARTEMIS_READ_TIMEOUT_S",
    "retry_after_s": "ARTEMIS_RETRY_AFTER_S",
    "warmup_runs": "ARTEMIS_WARMUP_RUNS",
    "log_level": "ARTEMIS_LOG_LEVEL",
    "provider": "ARTEMIS_PROVIDER",
    "precision": "ARTEMIS_PRECISION",
    "expert_parallelism": "ARTEMIS_EXPERT_PARALLELISM",
}


def _parse(name: str, raw: str) -> Any:
    kind = {f.name: f.type for f in fields(ServiceSettings)}[name]
    try:
        if name == "bundle":
            return Path(raw)
        if "int" in kind:
            return int(raw)
        if "float" in kind:
            return float(raw)
    except ValueError:
        raise ValueError(f"{ENV_NAMES[name]}={raw!r} is not a valid {kind}") from None
    return raw


def settings_from_env(environ: Mapping[str, str] | None = None) -> ServiceSettings:
    """Defaults overridden by the ``ARTEMIS_*`` variables that are set and non-empty."""
    env = os.environ if environ is None else environ
    values = {name: _parse(name, env[var]) for name, var in ENV_NAMES.items() if env.get(var)}
    return ServiceSettings(**values)


def default_bundle_dir(environ: Mapping[str, str] | None = None) -> Path:
    """``$ARTEMIS_DEMO_BUNDLE`` if set, else ``bundles/artemis-demo`` of the repository."""
    env = os.environ if environ is None else environ
    if env.get(DEMO_BUNDLE_ENV):
        return Path(env[DEMO_BUNDLE_ENV])
    return REPO_ROOT / DEMO_BUNDLE_RELATIVE
