"""JSON logs, one object per line, carrying the request id; health probes stay out.

The access log is written by the service's own middleware (uvicorn's is turned off) so that
every line has the request id, route, status and latency, and ``/healthz`` / ``/readyz``
probes do not flood it.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any

LOGGER_NAME = "artemis.service"
ACCESS_LOGGER_NAME = "artemis.service.access"
QUIET_PATHS = frozenset({"/healthz", "/readyz"})
RESERVED = frozenset(vars(logging.makeLogRecord({}))) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """Formats a record as one JSON object: time, level, logger, message and any extras."""

    def format(self, record: logging.LogRecord) -> str:
        payload: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        payload.update({k: v for k, v in vars(record).items() if k not in RESERVED})
        if record.exc_info:
            payload["exception"] = self.formatException(record.exc_info)
        return json.dumps(payload, default=str)


def configure_logging(level: str = "info") -> None:
    """Route the service's and uvicorn's loggers to stderr as JSON."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    for name in (LOGGER_NAME, "uvicorn", "uvicorn.error"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level.upper())
        logger.propagate = False
    logging.getLogger("uvicorn.access").disabled = True


def log_access(
    request_id: str, method: str, path: str, status: int, duration_ms: float, **extra: Any
) -> None:
    """One access line, unless the path is a health probe."""
    if path in QUIET_PATHS:
        return
    logging.getLogger(ACCESS_LOGGER_NAME).info(
        "%s %s %d",
        method,
        path,
        status,
        extra={
            "request_id": request_id,
            "method": method,
            "path": path,
            "status": status,
            "duration_ms": round(duration_ms, 3),
            **extra,
        },
    )
