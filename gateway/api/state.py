"""``GET /state``: measured and commanded attitude, tracking error, rates, drift, servo.

Served from the gateway's snapshot (built and serialised once per new estimate, not once per
request) on the event loop itself: no thread hand-off, no per-request model building, so
many readers cost the reader and the publishers next to nothing.
"""

from __future__ import annotations

from fastapi import APIRouter, Response

from gateway.api.deps import GatewayDep
from gateway.models import State

router = APIRouter(tags=["state"])


@router.get("/state", response_model=State, response_class=Response)
async def get_state(gateway: GatewayDep) -> Response:
    return Response(gateway.state_json(), media_type="application/json")
