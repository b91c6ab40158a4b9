"""``PUT /setpoint`` (and ``GET`` for the one in force): where the platform should point."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter

from gateway.api.deps import Authorized, GatewayDep
from gateway.models import Commanded, ErrorBody, SetpointRequest

router = APIRouter(tags=["setpoint"])


@router.put(
    "/setpoint",
    response_model=Commanded,
    dependencies=[Authorized],
    responses={
        409: {"model": ErrorBody, "description": "refused by the board (e.g. not armed)"},
        422: {"model": ErrorBody, "description": "invalid or outside the limits (never clipped)"},
        504: {"model": ErrorBody, "description": "no ack from the board after every retry"},
    },
)
async def put_setpoint(request: SetpointRequest, gateway: GatewayDep) -> Commanded:
    """Absent fields keep their value; returns once the board has acknowledged."""
    future, commanded = gateway.submit_setpoint(request)
    await asyncio.wrap_future(future)
    return commanded.model_copy(update={"acked": True})


@router.get("/setpoint", response_model=Commanded | None)
async def get_setpoint(gateway: GatewayDep) -> Commanded | None:
    return gateway.commanded
