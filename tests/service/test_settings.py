"""Settings are declared once: env names and CLI flags derive from the dataclass's fields and
stay exactly the names users have (``artemis serve --help``, the ``ARTEMIS_*`` variables)."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from artemis.service.cli import build_parser
from artemis.service.settings import (
    ENV_NAMES,
    FLAGS,
    ServiceSettings,
    help_text,
    settings_from_env,
)

# The public names as they were before they were generated: these must never change.
FLAG_NAMES = (
    "--bundle",
    "--host",
    "--port",
    "--threads",
    "--workers",
    "--expert-parallelism",
    "--queue-size",
    "--max-body-bytes",
    "--batch-max",
    "--batch-wait-ms",
    "--shutdown-grace-s",
    "--warmup-runs",
    "--read-timeout-s",
    "--log-level",
    "--provider",
    "--precision",
)
ENV_NAMES_TODAY = tuple(
    "ARTEMIS_" + name
    for name in [
        "BUNDLE",
        "HOST",
        "PORT",
        "THREADS",
        "WORKERS",
        "QUEUE_SIZE",
        "API_KEY",
        "MAX_BODY_BYTES",
        "MAX_SAMPLES",
        "MAX_IMAGE_PIXELS",
        "MAX_POINTS",
        "BATCH_MAX",
        "BATCH_WAIT_MS",
        "SHUTDOWN_GRACE_S",
        "READ_TIMEOUT_S",
        "RETRY_AFTER_S",
        "WARMUP_RUNS",
        "LOG_LEVEL",
        "PROVIDER",
        "PRECISION",
        "EXPERT_PARALLELISM",
    ]
)
ENV_ONLY = ("api_key", "max_samples", "max_image_pixels", "max_points", "retry_after_s")
DEFAULTS = {
    "bundle": None,
    "host": "127.0.0.1",
    "port": 8000,
    "threads": None,
    "workers": 1,
    "queue_size": 8,
    "api_key": None,
    "max_body_bytes": 32 * 1024 * 1024,
    "max_samples": 32,
    "max_image_pixels": 4096 * 4096,
    "max_points": None,
    "batch_max": 1,
    "batch_wait_ms": 2.0,
    "shutdown_grace_s": 30.0,
    "read_timeout_s": 15.0,
    "retry_after_s": 1,
    "warmup_runs": 1,
    "log_level": "info",
    "provider": "auto",
    "precision": "auto",
    "expert_parallelism": None,
}


def test_every_field_has_an_env_name_and_a_flag_or_is_env_only() -> None:
    names = [f.name for f in fields(ServiceSettings)]
    assert sorted(names) == sorted(DEFAULTS)
    assert sorted(ENV_NAMES.values()) == sorted(ENV_NAMES_TODAY)
    assert all(ENV_NAMES[name] == "ARTEMIS_" + name.upper() for name in names)
    for name in names:
        assert (name in FLAGS) != (name in ENV_ONLY), name
        assert ENV_NAMES[name] in help_text(name)


def test_generated_flags_are_todays() -> None:
    assert tuple(FLAGS.values()) == FLAG_NAMES
    actions = [a for a in build_parser()._actions if a.option_strings != ["-h", "--help"]]
    assert tuple(a.option_strings[0] for a in actions) == FLAG_NAMES
    assert all(a.help and a.default is None for a in actions)


def test_defaults_and_types() -> None:
    settings = ServiceSettings()
    assert {name: getattr(settings, name) for name in DEFAULTS} == DEFAULTS
    args = vars(
        build_parser().parse_args(
            ["--bundle", "b", "--port", "1", "--batch-wait-ms", "3", "--host", "h"]
        )
    )
    assert args["bundle"] == Path("b") and args["port"] == 1 and args["host"] == "h"
    assert isinstance(args["batch_wait_ms"], float)
    env = settings_from_env({"ARTEMIS_BUNDLE": "b", "ARTEMIS_READ_TIMEOUT_S": "2"})
    assert env.bundle == Path("b") and env.read_timeout_s == 2.0


def test_choices_are_enforced() -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--provider", "gpu"])
    assert build_parser().parse_args(["--precision", "bf16"]).precision == "bf16"
    with pytest.raises(ValueError, match="ARTEMIS_THREADS='x' is not a valid int"):
        settings_from_env({"ARTEMIS_THREADS": "x"})
