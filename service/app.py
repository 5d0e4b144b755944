"""The FastAPI application: :func:`create_app` assembles the state, lifespan, routes,
error handlers, middleware and OpenAPI document.

The pieces live in their own modules: :mod:`.state` (what the routes share, on
``app.state.service``), :mod:`.lifecycle` (verify → runtime → warm-up → ready, and shutdown),
:mod:`.routes` (the module-level router), :mod:`.oip_routes` (the Open Inference Protocol v2
under ``/v2``), :mod:`.handlers` (every error as the envelope) and
:mod:`.openapi` (the document as the service really behaves).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI

from artemis.service.handlers import install_handlers
from artemis.service.lifecycle import RuntimeFactory, lifespan
from artemis.service.loaded_bundle import LoadedBundle
from artemis.service.middleware import (
    ApiKeyMiddleware,
    BodyLimitMiddleware,
    RequestContextMiddleware,
)
from artemis.service.oip_routes import INFER_PATH
from artemis.service.oip_routes import router as oip_router
from artemis.service.openapi import build_openapi
from artemis.service.routes import router
from artemis.service.settings import ServiceSettings
from artemis.service.state import ServiceState

PROTECTED_PATHS = ("/plan", "/experts")
ROUTERS = (router, oip_router)


def is_protected(path: str) -> bool:
    """Whether ``path`` (or an OpenAPI path template) needs the API key, when one is set."""
    return path in PROTECTED_PATHS or INFER_PATH.fullmatch(path) is not None


def create_app(
    settings: ServiceSettings,
    runtime_factory: RuntimeFactory | None = None,
    on_fatal: Callable[[str], None] | None = None,
    *,
    bundle: LoadedBundle | None = None,
) -> FastAPI:
    """Build the app; nothing is loaded until the lifespan starts. ``bundle``: the settings'
    bundle, already loaded and verified (``artemis serve`` does that before uvicorn starts),
    so that start-up does not parse and hash it again."""
    state = ServiceState(settings)
    app = FastAPI(
        title="ARTEMIS planner",
        version="1",
        description="Autoregressive MoE end-to-end driving planner on onnxruntime (CPU).",
        lifespan=lifespan(state, runtime_factory, on_fatal, bundle),
        strict_content_type=False,
    )
    app.state.service = state
    install_handlers(app)
    for included in ROUTERS:
        app.include_router(included)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None or state.planner is None:
            document = build_openapi(
                app, state, ROUTERS, is_protected, secured=bool(settings.api_key)
            )
            if state.planner is None:  # before start-up: the default cameras, not cached
                return document
            app.openapi_schema = document
        return app.openapi_schema

    app.openapi = openapi
    app.add_middleware(
        ApiKeyMiddleware,
        api_key=settings.api_key,
        protected=PROTECTED_PATHS,
        patterns=(INFER_PATH,),
    )
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(
        RequestContextMiddleware, metrics=state.metrics, retry_after_s=settings.retry_after_s
    )
    return app
