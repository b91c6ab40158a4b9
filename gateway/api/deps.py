"""Dependencies, as ``Annotated`` aliases in one place: the gateway and the bearer token."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from gateway.service import Gateway

__all__ = ["GatewayDep", "Authorized", "get_gateway", "require_token"]

_bearer = HTTPBearer(auto_error=False, description="the token configured with --token")


async def get_gateway(request: Request) -> Gateway:  # async: no threadpool hop per request
    gateway = getattr(request.app.state, "gateway", None)
    if gateway is None:
        startup = getattr(request.app.state, "startup", None)
        phase = startup.phase if startup is not None else None
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, phase or "the gateway is not running"
        )
    return gateway  # type: ignore[no-any-return]


def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the configured bearer token is presented (no token configured: open)."""
    token = request.app.state.token
    if token is None:
        return
    expected = token.get_secret_value()
    given = credentials.credentials if credentials is not None else ""
    if not given or not secrets.compare_digest(given.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid bearer token is required for this request",
            headers={"WWW-Authenticate": "Bearer"},
        )


GatewayDep = Annotated[Gateway, Depends(get_gateway)]
Authorized = Depends(require_token)
