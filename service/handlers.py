"""Every error the app answers as the envelope ``{"error": {code, message, request_id}}``, or
under ``/v2`` as the Open Inference Protocol's ``{"error": message}``."""

from __future__ import annotations

import logging
from collections.abc import Mapping

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from artemis.service.errors import ApiError, code_for_status, error_payload
from artemis.service.logging import LOGGER_NAME
from artemis.service.middleware import request_id_of
from artemis.service.parsing import validation_message

log = logging.getLogger(LOGGER_NAME)


def error_response(
    request: Request,
    status: int,
    code: str,
    message: str,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """The error body of the request's route (:func:`.errors.error_payload`) with its id."""
    body = error_payload(request.scope.get("path", ""), code, message, request_id_of(request.scope))
    return JSONResponse(body, status_code=status, headers=headers)


def install_handlers(app: FastAPI) -> None:
    """HTTP errors (``ApiError`` with its code), validation errors (422) and anything else
    (500, logged) as the envelope."""

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if isinstance(exc, ApiError):
            return error_response(request, exc.status_code, exc.code, exc.message, exc.headers)
        return error_response(
            request, exc.status_code, code_for_status(exc.status_code), str(exc.detail), exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(request, 422, "validation_error", validation_message(exc.errors()))

    @app.exception_handler(Exception)
    async def internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", extra={"request_id": request_id_of(request.scope)})
        return error_response(request, 500, "internal", f"internal error: {type(exc).__name__}")
