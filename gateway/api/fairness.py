"""REST yields to the data path: a request waits (briefly) while the reader or a publisher works.

The reader thread, the publishing threads and the event loop share one interpreter, so one of
them runs at a time; a loop kept busy by many readers of ``/state`` would hold it for a switch
interval at every turn and leave the reader and the publishers behind (attitude on Zenoh fell
to a third of its rate). :class:`YieldToDataPath` makes REST the lowest priority instead:
before the app sees a request, while ``gateway().data_path_busy()`` it sleeps on the event loop
(which releases the interpreter) in steps of :data:`YIELD_S`, for at most :data:`MAX_WAIT_S`,
so REST still answers when the data path never rests. It runs inside the security layer and
does nothing before the gateway runs.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

__all__ = ["MAX_WAIT_S", "YIELD_S", "YieldToDataPath"]

YIELD_S = 0.001  # one event-loop timer step
MAX_WAIT_S = 0.01  # then the request goes ahead all the same


class YieldToDataPath:
    """ASGI middleware; ``gateway()`` gives the running gateway or None."""

    def __init__(self, app: Any, *, gateway: Callable[[], Any]) -> None:
        self.app = app
        self.gateway = gateway
        self.waits = 0  # requests that waited at least one step

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            gateway = self.gateway()
            if gateway is not None and gateway.data_path_busy():
                self.waits += 1
                deadline = time.monotonic() + MAX_WAIT_S
                while True:
                    await asyncio.sleep(YIELD_S)
                    if not gateway.data_path_busy() or time.monotonic() >= deadline:
                        break
        await self.app(scope, receive, send)
