"""``GET /health``: 200 when the gateway is fit for use, 503 (same body) when not.

It answers from the moment REST is up: while the gateway is still starting (kernels
compiling on a first start) the body is 503 with the start-up phase as its reason.
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from gateway import views
from gateway.models import Health

router = APIRouter(tags=["health"])


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "not healthy; `reasons` says why"}},
)
async def get_health(request: Request) -> JSONResponse:
    gateway = request.app.state.gateway
    if gateway is None:
        startup = request.app.state.startup
        settings = startup.settings if startup is not None else None
        health = views.starting_health(
            settings.device_name if settings is not None else "unknown",
            (settings.serial.port or "built-in simulator") if settings is not None else "-",
            (startup.phase if startup is not None else None) or "the gateway is not running",
        )
    else:
        health = gateway.health()
    return JSONResponse(health.model_dump(mode="json"), status_code=200 if health.ok else 503)
