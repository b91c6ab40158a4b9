"""What the board does, said once: mode changes and faults raised or cleared, as events.

:class:`BoardEvents` is fed every STATUS the board sends (``observe``, on the reader thread)
and compares it with the one before. Each mode change and each fault bit that appears or goes
becomes one :class:`~gateway.models.BoardEvent`: logged once (WARNING for a fault raised, with
its remedy), counted by kind, kept in a short history for ``/health``, and handed to every sink
(the Zenoh publisher puts it on ``stabplat/<device>/events``). Other records (an audit trail)
enter through :meth:`BoardEvents.publish`.

The remedies are here too, so a refused command (409) and a latched fault name the same way
out. This module does no I/O of its own and never blocks: a sink must only queue.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from gateway import models as m
from protocol.messages import BoardMode, Fault, NackReason, Status

__all__ = [
    "BoardEvents",
    "CLEAR_FAULTS",
    "fault_names",
    "fault_remedy",
    "nack_remedy",
    "EventSink",
]

log = logging.getLogger(__name__)

CLEAR_FAULTS = 'POST /mode {"action": "clear_faults"}'
ARM = 'POST /mode {"action": "arm"}'

# Why a fault latches and what to do, beyond clearing it (docs/protocol.md, faults).
_FAULT_CAUSE: dict[Fault, str] = {
    Fault.HEARTBEAT_LOST: "no heartbeat reached the board in time (gateway overloaded or link "
    "stalled); it went to neutral",
    Fault.SETPOINT_EXPIRED: "the setpoint's ttl ran out without a refresh; the board went to "
    "neutral",
    Fault.TORQUE_LIMIT: "a motor command was clipped (a blocked gimbal, or a step the motors "
    "cannot follow)",
    Fault.ANGLE_LIMIT: "a gimbal reached its angle limit",
    Fault.GYRO_SATURATED: "a gyro read full scale",
    Fault.ACC_SATURATED: "an accelerometer read full scale",
    Fault.LOOP_OVERRUN: "a control cycle overran its sample period",
    Fault.SUPPLY: "the supply voltage is out of range",
    Fault.OVERTEMP: "the board is too hot",
    Fault.ESTOP: "emergency stop (command or hardware input); motors are off",
    Fault.ENCODER: "an encoder read failed",
}

_NACK_REMEDY: dict[NackReason, str] = {
    NackReason.NOT_ARMED: f"the board is disarmed: arm it first with {ARM}",
    NackReason.ESTOP_LATCHED: f"emergency stop latched: {CLEAR_FAULTS}, then {ARM}",
    NackReason.FAULT_ACTIVE: (
        f"a latched fault forbids it (GET /health lists board_faults): {CLEAR_FAULTS}"
    ),
}

_MODE_OF_SETPOINT = {
    m.SetpointMode.STOW: BoardMode.STOW,
    m.SetpointMode.NEUTRAL: BoardMode.NEUTRAL,
    m.SetpointMode.ANGLE: BoardMode.ANGLE,
    m.SetpointMode.RATE: BoardMode.RATE,
}

EventSink = Callable[[m.BoardEvent], None]


def board_mode_of(mode: m.SetpointMode) -> BoardMode:
    """The board mode a setpoint of this mode puts the board in."""
    return _MODE_OF_SETPOINT[mode]


def fault_names(faults: Fault) -> list[str]:
    """The names of the set fault bits, lowest bit first."""
    return [f.name for f in Fault if f is not Fault.NONE and f in faults and f.name]


def fault_remedy(fault: Fault) -> str:
    """What a user does about a latched fault."""
    cause = _FAULT_CAUSE.get(fault, "latched by the board")
    return f"{cause}; once the cause is gone, clear it with {CLEAR_FAULTS}"


def nack_remedy(reason: NackReason | int) -> str | None:
    """The way out of a refused command, or None when there is nothing to do but fix it."""
    try:
        return _NACK_REMEDY.get(NackReason(reason))
    except ValueError:
        return None


def _mode_name(mode: BoardMode) -> str:
    return mode.name.lower()


class BoardEvents:
    """Turns the board's STATUS stream into events; thread-safe, never blocks."""

    def __init__(self, device: str, *, history: int = 20) -> None:
        self.device = device
        self._lock = threading.Lock()
        self._mode: BoardMode | None = None
        self._faults = Fault.NONE
        self._seq = 0
        self._sinks: list[EventSink] = []
        self.counts: dict[str, int] = dict.fromkeys(
            ("mode", "fault_raised", "fault_cleared", "setpoint_cleared", "audit"), 0
        )
        self.recent: deque[m.BoardEvent] = deque(maxlen=history)
        self.sink_errors = 0

    def add_sink(self, sink: EventSink) -> None:
        """``sink(event)`` gets every event, on the thread that made it; it must only queue."""
        self._sinks.append(sink)

    @property
    def mode(self) -> BoardMode | None:
        return self._mode

    @property
    def faults(self) -> Fault:
        return self._faults

    def observe(self, status: Status) -> list[m.BoardEvent]:
        """Compare a STATUS with the one before; emit and return the events it implies."""
        mode, faults = BoardMode(status.mode), Fault(status.faults)
        with self._lock:
            previous_mode, previous_faults = self._mode, self._faults
            self._mode, self._faults = mode, faults
        events: list[m.BoardEvent] = []
        for fault in Fault:
            if fault is Fault.NONE or not fault.name:
                continue
            was, now = fault in previous_faults, fault in faults
            if now and not was:
                remedy = fault_remedy(fault)
                events.append(
                    self._make("fault_raised", mode, previous_mode, fault.name, remedy, remedy)
                )
            elif was and not now:
                events.append(
                    self._make("fault_cleared", mode, previous_mode, fault.name, "cleared", None)
                )
        if mode != previous_mode:
            text = (
                f"board mode {_mode_name(mode)}"
                if previous_mode is None
                else f"board mode {_mode_name(previous_mode)} -> {_mode_name(mode)}"
            )
            events.append(self._make("mode", mode, previous_mode, None, text, None))
        for event in events:
            self._emit(event)
        return events

    def setpoint_cleared(self, reason: str) -> m.BoardEvent:
        """Say that the setpoint in force is no longer in force (ttl, heartbeat, fault, mode)."""
        event = self._make("setpoint_cleared", self._mode, self._mode, None, reason, None)
        self._emit(event)
        return event

    def publish(self, record: dict[str, Any]) -> m.BoardEvent:
        """Publish another record (an audit entry) on the same stream, as kind ``audit``."""
        detail = str(record.get("command", record.get("message", "record")))
        event = self._make("audit", self._mode, self._mode, None, detail, None, record=record)
        self._emit(event)
        return event

    def _make(
        self,
        kind: str,
        mode: BoardMode | None,
        previous: BoardMode | None,
        fault: str | None,
        message: str,
        remedy: str | None,
        record: dict[str, Any] | None = None,
    ) -> m.BoardEvent:
        with self._lock:
            self._seq += 1
            seq = self._seq
        return m.BoardEvent(
            device=self.device,
            seq=seq,
            t_host=time.time(),
            kind=kind,  # type: ignore[arg-type]
            board_mode=_mode_name(mode) if mode is not None else None,
            previous_mode=_mode_name(previous) if previous is not None else None,
            fault=fault,
            message=message,
            remedy=remedy,
            record=record,
        )

    def _emit(self, event: m.BoardEvent) -> None:
        with self._lock:
            self.counts[event.kind] = self.counts.get(event.kind, 0) + 1
            self.recent.append(event)
        if event.kind == "fault_raised":
            log.warning("board fault %s raised: %s", event.fault, event.remedy)
        elif event.kind == "fault_cleared":
            log.info("board fault %s cleared", event.fault)
        elif event.kind == "setpoint_cleared":
            log.warning("setpoint no longer in force: %s", event.message)
        elif event.kind == "mode":
            log.info("%s", event.message)
        for sink in self._sinks:
            try:
                sink(event)
            except Exception:  # a sink's bug must not cost the reader its status
                self.sink_errors += 1
                if self.sink_errors <= 3:
                    log.exception("an event sink failed")

    def history(self) -> list[m.BoardEvent]:
        with self._lock:
            return list(self.recent)

    def remedy(self) -> str | None:
        """What to do about the faults latched now (None when there are none)."""
        names = fault_names(self._faults)
        if not names:
            return None
        return f"board faults {', '.join(names)} latched: {CLEAR_FAULTS} once the cause is gone"

    def __repr__(self) -> str:
        mode = _mode_name(self._mode) if self._mode is not None else None
        return f"BoardEvents(mode={mode!r}, faults={fault_names(self._faults)}, **{self.counts})"
