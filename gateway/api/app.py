"""The FastAPI application: routers, the error handler, and the gateway in its lifespan.

The gateway (link, pipeline, Zenoh session) is entered in ``lifespan`` and closed when the
server stops; nothing is opened at import time or when the app object is built.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI

from gateway.api import capabilities, config, health, mode, setpoint, state, stats
from gateway.api.errors import install_error_handlers
from gateway.runtime import Startup
from gateway.service import Gateway
from gateway.settings import GatewaySettings

__all__ = ["create_app"]

_DESCRIPTION = """
Point a three-axis stabilised platform and read its attitude and health.

Every request that changes something (PUT, PATCH, POST) needs `Authorization: Bearer <token>`
when a token is configured. Angles in degrees, rates in degrees per second; roll about X,
pitch about Y, azimuth about Z. The same data streams over Zenoh under `stabplat/<device>/`.
"""


def create_app(
    settings: GatewaySettings,
    gateway_factory: Callable[[GatewaySettings], Gateway] = Gateway,
    on_start_failed: Callable[[BaseException], None] | None = None,
) -> FastAPI:
    """The app; ``gateway_factory`` builds the gateway when the server starts (on a thread of
    its own: ``on_start_failed(exc)`` hears when that fails)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Built on a thread of its own (gateway.runtime): REST answers while kernels compile.
        with Startup(
            settings, gateway_factory, on_ready=_publish_to(app), on_failed=on_start_failed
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
    )
    app.state.token = settings.http.token
    app.state.gateway = None
    app.state.startup = None
    for module in (health, state, stats, config, setpoint, capabilities, mode):
        app.include_router(module.router)
    install_error_handlers(app)
    return app


def _publish_to(app: FastAPI) -> Callable[[Gateway], None]:
    def ready(gateway: Gateway) -> None:
        app.state.gateway = gateway  # one reference assignment: safe from the starter thread

    return ready
