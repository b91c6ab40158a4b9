"""``GET /stats``: counters of the link, decoder, pipeline, publishers and commands."""

from __future__ import annotations

from fastapi import APIRouter

from gateway.api.deps import GatewayDep
from gateway.models import Stats

router = APIRouter(tags=["stats"])


@router.get("/stats", response_model=Stats)
async def get_stats(gateway: GatewayDep) -> Stats:
    return gateway.stats()
