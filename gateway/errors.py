"""The gateway's exceptions: one root, leaves by cause.

Foreign exceptions (pyserial, OSError, zenoh) are translated at the I/O boundary with
``raise ... from exc``; the REST layer maps these to HTTP status codes in one handler
(``gateway.api.errors``), never deeper in the domain.
"""

from __future__ import annotations

__all__ = [
    "GatewayError",
    "LinkError",
    "LinkLostError",
    "LinkOpenError",
    "LinkEndedError",
    "RecordingError",
    "CommandError",
    "CommandFailedError",
    "CommandTimeoutError",
    "CommandRejectedError",
    "SetpointError",
    "SetpointLimitError",
    "ConfigError",
    "NotReadyError",
]


class GatewayError(Exception):
    """Root of every error the gateway raises on purpose."""


class LinkError(GatewayError, ConnectionError):
    """The byte link to the board failed."""


class LinkOpenError(LinkError):
    """The port could not be opened (absent, busy, permission)."""


class LinkLostError(LinkError):
    """An open port vanished (USB unplugged, pty closed, socket reset)."""


class LinkEndedError(LinkError, EOFError):
    """The source has ended for good (a recording played to its end, or unreadable): the link
    reports down and stops retrying."""


class RecordingError(GatewayError, ValueError):
    """A recording file is missing, unreadable or malformed, or cannot be written."""


class CommandError(GatewayError):
    """A command to the board did not succeed."""


class CommandTimeoutError(CommandError, TimeoutError):
    """No ack arrived within the timeout, after every retry."""


class CommandRejectedError(CommandError):
    """The board answered with a nack; ``reason`` is the nack's reason code (a
    ``protocol.NackReason`` when known, else the raw code; None when not given)."""

    def __init__(self, message: str, reason: int | None = None) -> None:
        super().__init__(message)
        self.reason = reason


class CommandFailedError(CommandError):
    """The command could not be sent (link down, sender stopped)."""


class SetpointError(GatewayError, ValueError):
    """A setpoint is not valid as a whole (mode/field combination)."""


class SetpointLimitError(SetpointError):
    """A setpoint lies outside the platform's limits; it is refused, never clipped."""


class ConfigError(GatewayError, ValueError):
    """A configuration change is not valid."""


class NotReadyError(GatewayError):
    """The requested data does not exist yet (no telemetry received)."""
