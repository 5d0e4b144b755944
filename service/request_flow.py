"""The flow every planning route shares (``POST /plan``, ``POST /v2/models/{name}/infer``):
admission from the headers alone, the body within ``read_timeout_s``, the work on an admission
worker thread (never the event loop), clients that leave, and failures as a 500 whose details
stay in the log.

Both routes check readiness (:func:`not_ready`) and their Content-Type first, then hand
:func:`run_admitted` the work of their encoding: parse, validate, plan, serialise.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from fastapi import Request
from fastapi.responses import JSONResponse, Response

from artemis.service.errors import ApiError, ClientGone
from artemis.service.handlers import error_response
from artemis.service.logging import LOGGER_NAME
from artemis.service.middleware import CLIENT_CLOSED_STATUS, request_id_of
from artemis.service.request_body import DisconnectWatch, read_body
from artemis.service.state import ServiceState

log = logging.getLogger(LOGGER_NAME)
T = TypeVar("T")
# work(body, request_id, admitted_at, gone): the request's work on the worker thread.
Work = Callable[[bytes, str, float, threading.Event], T]


def not_ready(request: Request, state: ServiceState) -> JSONResponse:
    """503 ``not_ready`` (warming up, or why warm-up failed) with ``Retry-After``."""
    message = state.warmup_error or "warming up"
    headers = {"Retry-After": str(state.settings.retry_after_s)}
    return error_response(request, 503, "not_ready", message, headers)


async def run_admitted(request: Request, state: ServiceState, work: Work[T]) -> T | Response:
    """Admit the request (503 at once beyond capacity), read its body (408, 413), run
    ``work`` on a worker; a client gone meanwhile gets the 499 response, unplanned."""
    request_id = request_id_of(request.scope) or ""
    admitted_at = time.perf_counter()
    try:
        slot = state.admission.reserve()
    except ApiError as exc:
        state.metrics.rejected.labels(reason=exc.code).inc()
        raise
    with slot:
        try:
            body = await read_body(request.receive, state.settings.read_timeout_s)
        except ClientGone:
            state.metrics.abandoned.labels(stage="body").inc()
            return Response(status_code=CLIENT_CLOSED_STATUS)
        watch = DisconnectWatch(request.receive)
        try:
            future = slot.start(work, body, request_id, admitted_at, watch.gone)
            return await asyncio.wrap_future(future)
        except ApiError:
            raise
        except ClientGone as gone:
            state.metrics.abandoned.labels(stage=str(gone)).inc()
            return Response(status_code=CLIENT_CLOSED_STATUS)
        except Exception as exc:
            # The details stay in the log (found by the request id); the client gets none.
            log.exception("planning failed", extra={"request_id": request_id})
            raise ApiError(
                500,
                "runtime_error",
                f"planning failed (internal error); see the server log for request {request_id}",
            ) from exc
        finally:
            watch.stop()
