"""The one place domain errors become HTTP status codes, and the shape of every error body.

Every error answers JSON ``{"detail": ..., "error": kind}``. Validation errors list each
problem as ``{"loc", "msg", "type"}`` and never echo the input back: an echoed NaN cannot be
encoded as JSON (FastAPI's own handler then fails with a plain-text 500), and an echoed body
is as large as the body.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from gateway.errors import (
    CommandFailedError,
    CommandRejectedError,
    CommandTimeoutError,
    ConfigError,
    GatewayError,
    LinkError,
    NotReadyError,
    SetpointError,
)

__all__ = ["install_error_handlers", "status_for", "validation_detail"]

log = logging.getLogger(__name__)

_STATUS: list[tuple[type[GatewayError], int, str]] = [
    (SetpointError, status.HTTP_422_UNPROCESSABLE_CONTENT, "invalid"),
    (ConfigError, status.HTTP_422_UNPROCESSABLE_CONTENT, "invalid"),
    (CommandRejectedError, status.HTTP_409_CONFLICT, "conflict"),
    (CommandTimeoutError, status.HTTP_504_GATEWAY_TIMEOUT, "failed"),
    (CommandFailedError, status.HTTP_503_SERVICE_UNAVAILABLE, "unavailable"),
    (LinkError, status.HTTP_503_SERVICE_UNAVAILABLE, "unavailable"),
    (NotReadyError, status.HTTP_503_SERVICE_UNAVAILABLE, "not_ready"),
]

MAX_ERRORS = 10  # problems listed per answer
MAX_TEXT = 200  # characters per message
MAX_LOC = 64  # characters per location part (a key the client made up can be any length)


def status_for(exc: GatewayError) -> tuple[int, str]:
    for cls, code, kind in _STATUS:
        if isinstance(exc, cls):
            return code, kind
    return status.HTTP_500_INTERNAL_SERVER_ERROR, "failed"


def _short(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def validation_detail(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, object]]:
    """pydantic's error list, bounded and without the input values: ``[{loc, msg, type}]``."""
    out: list[dict[str, object]] = []
    for count, err in enumerate(errors):
        if count == MAX_ERRORS:
            out.append({"loc": [], "msg": "further problems not listed", "type": "truncated"})
            break
        loc = [p if isinstance(p, int) else _short(str(p), MAX_LOC) for p in err.get("loc", ())]
        msg = str(err.get("msg", ""))
        ctx = err.get("ctx")
        if err.get("type") == "json_invalid" and isinstance(ctx, Mapping) and "error" in ctx:
            msg = f"{msg}: {ctx['error']}"
        out.append({"loc": loc, "msg": _short(msg, MAX_TEXT), "type": str(err.get("type", ""))})
    return out


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(GatewayError)
    async def _gateway_error(request: Request, exc: GatewayError) -> JSONResponse:
        code, kind = status_for(exc)
        return JSONResponse({"detail": _short(str(exc), 2000), "error": kind}, status_code=code)

    @app.exception_handler(RequestValidationError)
    async def _invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(
            {"detail": validation_detail(exc.errors()), "error": "invalid"},
            status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # Starlette logs the traceback too; the client gets JSON, never a plain-text 500.
        return JSONResponse(
            {"detail": f"internal error ({type(exc).__name__}); see the gateway's log",
             "error": "failed"},
            status_code=status.HTTP_500_INTERNAL_SERVER_ERROR,
        )  # fmt: skip
