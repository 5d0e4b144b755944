"""Service settings: defaults, then ``ARTEMIS_*`` environment variables, then CLI flags.

Every knob of the service is declared once, as a field of :class:`ServiceSettings` with its
help text; its environment variable (``ARTEMIS_`` + the name in capitals) and its CLI flag
(``--`` + the name with dashes) are derived from the field, so that tests, the CLI and the
container agree on one set of names. Defaults are chosen for one CPU container serving one
bundle.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from dataclasses import Field, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, get_args, get_type_hints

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


def about(
    help: str,
    *,
    flag: bool = True,
    shown_default: str | None = None,
    choices: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """A settings field's metadata: its help text; ``flag=False``: environment only (no CLI
    flag); ``shown_default``: how the help states the default (else the value itself)."""
    return {"help": help, "flag": flag, "shown_default": shown_default, "choices": choices}


@dataclass(frozen=True)
class ServiceSettings:
    """All service settings; each field's help is in its metadata (:func:`about`), and its
    ``ARTEMIS_*`` variable and CLI flag are derived from its name (:data:`ENV_NAMES`,
    :data:`FLAGS`).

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

    bundle: Path | None = field(
        default=None, metadata=about("bundle directory", shown_default="the demo bundle")
    )
    host: str = field(default="127.0.0.1", metadata=about("bind address"))
    port: int = field(default=8000, metadata=about("port, 0 picks a free one"))
    threads: int | None = field(
        default=None,
        metadata=about(
            "intra-op threads per run", shown_default="the CPU share per run or 1, timed at warm-up"
        ),
    )
    workers: int = field(default=1, metadata=about("concurrent planning runs"))
    expert_parallelism: int | None = field(
        default=None,
        metadata=about("experts of a decoder step run at once", shown_default="timed at warm-up"),
    )
    queue_size: int = field(default=8, metadata=about("requests that may wait"))
    api_key: str | None = field(
        default=None,
        metadata=about(
            "bearer token that /plan and /experts require", flag=False, shown_default="unset"
        ),
    )
    max_body_bytes: int = field(
        default=32 * MIB,
        metadata=about("request body limit in bytes", shown_default="33554432 (32 MiB)"),
    )
    max_samples: int = field(default=32, metadata=about("limit of options.samples", flag=False))
    max_image_pixels: int = field(
        default=4096 * 4096,
        metadata=about(
            "pixels per camera image, checked from its header",
            flag=False,
            shown_default="16777216 (4096²)",
        ),
    )
    max_points: int | None = field(
        default=None,
        metadata=about(
            "LiDAR points per request, at most the bundle's own limit",
            flag=False,
            shown_default="the bundle's lidar.max_points",
        ),
    )
    batch_max: int = field(default=1, metadata=about("micro-batch size, 1 = off"))
    batch_wait_ms: float = field(default=2.0, metadata=about("micro-batch wait in ms"))
    shutdown_grace_s: float = field(default=30.0, metadata=about("graceful shutdown in seconds"))
    warmup_runs: int = field(default=1, metadata=about("warm-up plans before ready"))
    read_timeout_s: float = field(
        default=15.0, metadata=about("seconds the body must arrive within")
    )
    retry_after_s: int = field(
        default=1, metadata=about("Retry-After of a 503 in seconds", flag=False)
    )
    log_level: str = field(default="info", metadata=about("log level"))
    provider: str = field(
        default="auto",
        metadata=about(
            "execution provider of every graph",
            shown_default="auto, the bundle's plan",
            choices=PROVIDER_CHOICES,
        ),
    )
    precision: str = field(
        default="auto",
        metadata=about("inference precision, bf16 on OpenVINO only", choices=PRECISION_CHOICES),
    )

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


ENV_PREFIX = "ARTEMIS_"
SETTING_FIELDS: dict[str, Field] = {f.name: f for f in fields(ServiceSettings)}
# Field → its environment variable, and field → its CLI flag (environment-only fields have none).
ENV_NAMES: dict[str, str] = {name: ENV_PREFIX + name.upper() for name in SETTING_FIELDS}
FLAGS: dict[str, str] = {
    name: "--" + name.replace("_", "-") for name, f in SETTING_FIELDS.items() if f.metadata["flag"]
}


def value_type(name: str) -> type:
    """The type a setting's text is parsed into (``int | None`` → ``int``)."""
    hint = get_type_hints(ServiceSettings)[name]
    members = [t for t in get_args(hint) if t is not type(None)] or [hint]
    return members[0]


def help_text(name: str) -> str:
    """The field's help with its environment variable and default."""
    f = SETTING_FIELDS[name]
    shown = f.metadata["shown_default"] or f.default
    return f"{f.metadata['help']} ({ENV_NAMES[name]}; default: {shown})"


def add_setting_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per field in :data:`FLAGS`, unset (None) unless given."""
    for name, flag in FLAGS.items():
        kind = value_type(name)
        parser.add_argument(
            flag,
            type=None if kind is str else kind,
            choices=SETTING_FIELDS[name].metadata["choices"],
            help=help_text(name),
        )


def _parse(name: str, raw: str) -> Any:
    try:
        return value_type(name)(raw)
    except ValueError:
        kind = SETTING_FIELDS[name].type
        raise ValueError(f"{ENV_NAMES[name]}={raw!r} is not a valid {kind}") from None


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
