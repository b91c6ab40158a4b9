"""The FastAPI application: routers, the error handler, and the gateway in its lifespan.

The gateway (link, pipeline, Zenoh session) is entered in ``lifespan`` and closed when the
server stops; nothing is opened at import time or when the app object is built.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import AbstractContextManager, ExitStack, asynccontextmanager
from typing import Any

from fastapi import FastAPI

from gateway import metrics
from gateway.api import capabilities, config, health, live, mode, setpoint, state, stats
from gateway.api.errors import install_error_handlers
from gateway.api.web import install_web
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
    sinks: Sequence[Callable[[Gateway], AbstractContextManager[Any]]] = (),
) -> FastAPI:
    """The app; ``gateway_factory`` builds the gateway when the server starts.

    Each of ``sinks`` (MCAP, Foxglove) is entered with the running gateway and closed before it.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with gateway_factory(settings) as gateway, ExitStack() as extras:
            app.state.sinks = [extras.enter_context(attach(gateway)) for attach in sinks]
            app.state.gateway = gateway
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
    for module in (health, state, stats, config, setpoint, capabilities, mode):
        app.include_router(module.router)
    app.include_router(live.router)
    app.include_router(metrics.router)
    install_web(app)
    install_error_handlers(app)
    return app
