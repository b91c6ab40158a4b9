"""``GET /live``: the gateway's telemetry as a server-sent-events stream (the live page uses it).

Each event is named after the Zenoh key whose JSON it carries (docs/zenoh.md, schemas in
docs/schemas/): ``attitude`` and ``servo`` at the stream rate (``hz``, 30 by default, only when
there is something new), ``drift`` at 5 Hz, ``health`` at 2 Hz, ``stats`` at 1 Hz, and
``commanded`` (the body of ``GET /setpoint``, ``null`` when none) whenever it changes.

The stream reads the gateway's views on the event loop at its own pace: nothing is added to
the reader thread, and a slow or gone client costs nothing but its own connection. The views
are snapshots (one model per batch), and an event is encoded once per snapshot however many
pages stream it.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from gateway.api.deps import GatewayDep
from gateway.service import Gateway

__all__ = ["router", "LiveCounters", "live_counters", "sse_event"]

router = APIRouter(tags=["live"])

# Per-second rates of the slower events (the fast ones follow ``hz``).
_SLOW_HZ = {"drift": 5.0, "health": 2.0, "stats": 1.0}


@dataclass(slots=True)
class LiveCounters:
    """How many clients are streaming now, have ever connected, and events sent."""

    clients: int = 0
    connects: int = 0
    events: int = 0


def live_counters(request_or_app: Any) -> LiveCounters:
    """The app's counters (made on first use; ``request.app`` or the app itself)."""
    app = getattr(request_or_app, "app", request_or_app)
    counters = getattr(app.state, "live", None)
    if counters is None:
        counters = app.state.live = LiveCounters()
    return counters  # type: ignore[no-any-return]


# event name -> (the model last encoded, its event): the streams share one encoding
_encoded: dict[str, tuple[BaseModel, str]] = {}


def sse_event(name: str, data: BaseModel | None) -> str:
    """One server-sent event: ``event: name`` and the model's JSON (``null`` for None)."""
    if data is None:
        return f"event: {name}\ndata: null\n\n"
    held = _encoded.get(name)
    if held is not None and held[0] is data:
        return held[1]
    event = f"event: {name}\ndata: {data.model_dump_json()}\n\n"
    _encoded[name] = (data, event)
    return event


async def _events(gateway: Gateway, hz: float, counters: LiveCounters) -> AsyncIterator[str]:
    period = 1.0 / hz
    due = dict.fromkeys(_SLOW_HZ, 0.0)
    last_t_board: float | None = None
    last_servo: float | None = None
    commanded_sent: Any = object()  # nothing sent yet
    counters.clients += 1
    counters.connects += 1
    try:
        yield f"retry: 1000\nevent: hello\ndata: {json.dumps({'device': gateway.device})}\n\n"
        while True:
            now = time.monotonic()
            out: list[str] = []
            attitude = gateway.attitude()
            if attitude is not None and attitude.t_board_s != last_t_board:
                last_t_board = attitude.t_board_s
                out.append(sse_event("attitude", attitude))
            latest = gateway.pipeline.latest
            if latest is not None and latest.arrival_mono != last_servo:
                last_servo = latest.arrival_mono
                out.append(sse_event("servo", gateway.servo(latest)))
            commanded = gateway.commanded
            if commanded is not commanded_sent:
                commanded_sent = commanded
                out.append(sse_event("commanded", commanded))
            for name, rate in _SLOW_HZ.items():
                if now >= due[name]:
                    due[name] = now + 1.0 / rate
                    view = getattr(gateway, name)()
                    out.append(sse_event(name, view))
            if out:
                counters.events += len(out)
                yield "".join(out)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))
    finally:
        counters.clients -= 1


@router.get(
    "/live",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "server-sent events named attitude, servo, drift, health, stats, "
            "commanded; each `data:` is the JSON of the Zenoh key of that name",
        }
    },
)
async def get_live(
    request: Request,
    gateway: GatewayDep,
    hz: float = Query(30.0, ge=1.0, le=100.0, description="attitude and servo events per second"),
) -> StreamingResponse:
    """The live telemetry stream (the page at ``/`` draws it)."""
    return StreamingResponse(
        _events(gateway, hz, live_counters(request)),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
