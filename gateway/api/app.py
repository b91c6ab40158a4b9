"""The FastAPI application: routers, the error handler, and the gateway in its lifespan.

The gateway (link, pipeline, Zenoh session) is entered in ``lifespan`` and closed when the
server stops; nothing is opened at import time or when the app object is built.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractContextManager, asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from gateway import metrics
from gateway.api import capabilities, config, health, live, mode, setpoint, state, stats
from gateway.api.errors import install_error_handlers
from gateway.api.guard import Guard
from gateway.api.web import install_web
from gateway.runtime import Startup
from gateway.security import Refusals, rest_credentials
from gateway.service import Gateway
from gateway.settings import GatewaySettings

__all__ = ["create_app"]

_DESCRIPTION = """
Point a three-axis stabilised platform and read its attitude and health.

Every request that changes something (PUT, PATCH, POST) needs `Authorization: Bearer <token>`
when a token is configured (401 `{"detail": ..., "error": "unauthorized"}` otherwise), and
every read too when a read token is configured (`/health` and these pages stay open). Bodies
over the configured limit (64 KiB by default) get 413 without being read. Angles in degrees,
rates in degrees per second; roll about X, pitch about Y, azimuth about Z. The same data
streams over Zenoh under `stabplat/<device>/`.
"""


def create_app(
    settings: GatewaySettings,
    gateway_factory: Callable[[GatewaySettings], Gateway] = Gateway,
    on_start_failed: Callable[[BaseException], None] | None = None,
    sinks: Sequence[Callable[[Gateway], AbstractContextManager[Any]]] = (),
) -> FastAPI:
    """The app; ``gateway_factory`` builds the gateway when the server starts (on a thread of
    its own: ``on_start_failed(exc)`` hears when that fails).

    Each of ``sinks`` (MCAP, Foxglove) is entered with the running gateway and closed before it.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Built on a thread of its own (gateway.runtime): REST answers while kernels compile.
        with Startup(
            settings, gateway_factory, on_ready=_publish_to(app, sinks), on_failed=on_start_failed
        ) as startup:
            app.state.startup = startup
            app.state.token = settings.http.token
            yield
            app.state.gateway = None

    app = FastAPI(
        title="stabplat gateway",
        version="1",
        description=_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served offline by install_web
        redoc_url=None,
    )
    app.state.token = settings.http.token
    app.state.gateway = None
    app.state.startup = None
    sec = settings.security
    fallback = Refusals()  # before the gateway runs

    def refusals() -> Refusals:
        gateway = getattr(app.state, "gateway", None)
        return getattr(gateway, "refusals", fallback)

    app.add_middleware(
        Guard,
        credentials=rest_credentials(settings),
        operator_required=settings.http.token is not None or sec.mode != "open",
        reader_required=sec.read_token is not None,
        max_body_bytes=sec.max_body_bytes,
        refusals=refusals,
    )
    if sec.cors_origins:  # outermost, so that refusals carry the CORS headers too
        app.add_middleware(
            CORSMiddleware,
            allow_origins=sec.cors_origins,
            allow_methods=["GET", "PUT", "PATCH", "POST"],
            allow_headers=["Authorization", "Content-Type"],
        )
    for module in (health, state, stats, config, setpoint, capabilities, mode):
        app.include_router(module.router)
    app.include_router(live.router)
    app.include_router(metrics.router)
    install_web(app)
    install_error_handlers(app)
    return app


def _publish_to(
    app: FastAPI, sinks: Sequence[Callable[[Gateway], AbstractContextManager[Any]]]
) -> Callable[[Gateway], None]:
    def ready(gateway: Gateway) -> None:
        app.state.sinks = [gateway.attach(attach(gateway)) for attach in sinks]
        app.state.gateway = gateway  # one reference assignment: safe from the starter thread

    return ready
