"""The REST front door, as one ASGI middleware: authority first, then a bounded body, then audit.

Before anything reads the body: a change (PUT, PATCH, POST, DELETE) needs an operator's bearer
token (when one is configured), a read needs a reader's or an operator's when
``security.read_token`` is set (``/health`` and the OpenAPI pages stay open); a declared
``Content-Length`` over ``security.max_body_size`` is answered 413 at once, and a body without
one (chunked) is counted as it streams in and cut off at the limit. Nothing of the input is ever
echoed. Every change is an audit record (``gateway.audit``) with the subject the token stands
for and the status it got; refusals for want of authority are also counted
(``gateway.security.Refusals``).

It never parses a body and holds no state but counters.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from gateway.audit import audit
from gateway.security import Refusals, RestCredential, match_token

__all__ = ["Guard", "OPEN_PATHS"]

# Readable without the read token: the container health check and the API description.
OPEN_PATHS = frozenset({"/health", "/docs", "/docs/oauth2-redirect", "/openapi.json", "/redoc"})
_CHANGES = frozenset({"PUT", "PATCH", "POST", "DELETE"})
_COMMANDS = {"/setpoint": "setpoint", "/mode": "mode", "/config": "config"}

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Any]
Send = Callable[[Message], Any]


class _BodyTooLarge(Exception):
    """Raised into the app from ``receive`` when a streamed body passes the limit."""


def _result(status: int) -> str:
    if status < 400:
        return "ok"
    return {401: "refused", 403: "refused", 413: "too_large", 422: "invalid"}.get(status, "failed")


class Guard:
    """``app.add_middleware(Guard, ...)``; see the module docstring for what it checks."""

    def __init__(
        self,
        app: Any,
        *,
        credentials: list[RestCredential],
        operator_required: bool,
        reader_required: bool,
        max_body_bytes: int,
        refusals: Callable[[], Refusals],
    ) -> None:
        self.app = app
        self.credentials = credentials
        self.operator_required = operator_required
        self.reader_required = reader_required
        self.max_body_bytes = max_body_bytes
        self.refusals = refusals

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        change = method in _CHANGES
        headers = {k.lower(): v for k, v in scope.get("headers", [])}
        client = scope.get("client") or ("?", 0)
        credential = self._credential(headers.get(b"authorization", b""))
        subject = credential.subject if credential else f"anonymous@{client[0]}"
        command = _COMMANDS.get(path, f"{method} {path}")

        needed = None
        if change and self.operator_required:
            needed = "operator"
        elif not change and self.reader_required and path not in OPEN_PATHS:
            needed = "reader"
        if method == "OPTIONS":  # a CORS preflight carries no credentials
            needed = None
        if needed is not None and (
            credential is None or (needed == "operator" and credential.role != "operator")
        ):
            reason = "no valid bearer token" if credential is None else f"{credential.role} token"
            if change:
                self.refusals().refuse("rest", subject, command, reason)
                audit(subject, command, "refused", channel="rest", status=401, reason=reason)
            await _error(
                send,
                401,
                "unauthorized",
                f"a valid {needed} bearer token is required for this request",
                [(b"www-authenticate", b"Bearer")],
            )
            return

        declared = headers.get(b"content-length")
        if declared is not None and not declared.strip().isdigit():
            await _error(send, 400, "invalid", "Content-Length is not a number")
            return
        if declared is not None and int(declared) > self.max_body_bytes:
            if change:
                audit(subject, command, "too_large", channel="rest", status=413)
            await _too_large(send, self.max_body_bytes)
            return

        received = 0
        exceeded = False
        status = 500
        started = False

        async def limited_receive() -> Message:
            nonlocal received, exceeded
            message: Message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    exceeded = True
                    raise _BodyTooLarge
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal status, started
            if exceeded:  # the app's answer to a cut-off body is replaced by the 413
                return
            if message["type"] == "http.response.start":
                status, started = int(message["status"]), True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracked_send)
        except _BodyTooLarge:
            exceeded = True
        if exceeded:
            status = 413
            if not started:
                await _too_large(send, self.max_body_bytes)
        if change:
            audit(subject, command, _result(status), channel="rest", status=status)

    def _credential(self, header: bytes) -> RestCredential | None:
        scheme, _, token = header.decode("latin-1").partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            return None
        return match_token(self.credentials, token.strip())


async def _error(
    send: Send,
    status: int,
    error: str,
    detail: str,
    extra_headers: list[tuple[bytes, bytes]] | None = None,
) -> None:
    body = json.dumps({"detail": detail, "error": error}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *(extra_headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _too_large(send: Send, limit: int) -> None:
    await _error(send, 413, "too_large", f"the request body exceeds {limit} bytes")
