"""``GET /capabilities``: axes, limits, modes, encoder resolution."""

from __future__ import annotations

from fastapi import APIRouter

from gateway.api.deps import GatewayDep
from gateway.models import Capabilities

router = APIRouter(tags=["capabilities"])


@router.get("/capabilities", response_model=Capabilities)
async def get_capabilities(gateway: GatewayDep) -> Capabilities:
    return gateway.capabilities()
