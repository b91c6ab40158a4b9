"""The audit trail: one record per command (who, what, with which result), wherever it came from.

``audit(subject, command, result, **fields)`` logs the record on the ``stabplat.audit`` logger
(one line, ``key=value``) and hands it, as a dict, to every sink registered with
:func:`add_sink` (the events publisher puts it on ``stabplat/<device>/events``). A sink that
raises is logged and kept; it never costs the caller its command. Secrets never go in a record:
callers pass the subject a credential stands for, not the credential.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["audit", "add_sink", "remove_sink", "Sink"]

log = logging.getLogger("stabplat.audit")

Sink = Callable[[dict[str, Any]], None]

_sinks: list[Sink] = []
_lock = threading.Lock()


def add_sink(sink: Sink) -> None:
    """Call ``sink(record)`` for every audit record from now on."""
    with _lock:
        _sinks.append(sink)


def remove_sink(sink: Sink) -> None:
    """Stop calling ``sink`` (absent: nothing happens)."""
    with _lock:
        if sink in _sinks:
            _sinks.remove(sink)


def audit(subject: str, command: str, result: str, **fields: Any) -> dict[str, Any]:
    """Record that ``subject`` asked for ``command`` and got ``result``; returns the record."""
    record: dict[str, Any] = {
        "t_host": time.time(),
        "subject": subject,
        "command": command,
        "result": result,
        **fields,
    }
    log.info(
        "subject=%s command=%s result=%s%s",
        subject,
        command,
        result,
        "".join(f" {k}={v!r}" for k, v in fields.items()),
    )
    with _lock:
        sinks = list(_sinks)
    for sink in sinks:
        try:
            sink(record)
        except Exception:
            log.exception("an audit sink failed (the record was logged)")
    return record
