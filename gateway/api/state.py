"""``GET /state``: measured and commanded attitude, tracking error, rates, drift, servo.

The body is the gateway's snapshot: built and serialised once per new estimate or servo
snapshot (``Gateway.state_json``), never per request. :class:`StateFastPath` sends those bytes
straight from the ASGI layer, inside the security layer (``gateway.api.guard``: authority and
body caps are checked first) but before Starlette's router and FastAPI's dependency solving,
which cost more than the answer itself: twenty readers then cost the reader thread and the
publishers next to nothing. The route below describes the same answer in the OpenAPI schema and
serves it whenever the fast path does not (no gateway yet: 503 from the dependency).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Response

from gateway.api.deps import GatewayDep
from gateway.models import State

__all__ = ["StateFastPath", "router"]

log = logging.getLogger(__name__)

router = APIRouter(tags=["state"])

_HEADERS = [(b"content-type", b"application/json")]


@router.get("/state", response_model=State, response_class=Response)
async def get_state(gateway: GatewayDep) -> Response:
    return Response(gateway.state_json(), media_type="application/json")


class StateFastPath:
    """ASGI middleware: ``GET /state`` answered with ``gateway().state_json()`` as it is.

    ``gateway()`` gives the running gateway or None (then, and on any error, the request goes
    on to the app, whose route and error handlers answer it as usual)."""

    def __init__(self, app: Any, *, gateway: Callable[[], Any]) -> None:
        self.app = app
        self.gateway = gateway

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope["method"] == "GET" and scope["path"] == "/state":
            gateway = self.gateway()
            body: bytes | None = None
            if gateway is not None:
                try:
                    body = gateway.state_json()
                except Exception:  # the route's error handling answers it
                    log.exception("GET /state from the snapshot failed")
            if body is not None:
                await send(
                    {
                        "type": "http.response.start",
                        "status": 200,
                        "headers": [*_HEADERS, (b"content-length", b"%d" % len(body))],
                    }
                )
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
