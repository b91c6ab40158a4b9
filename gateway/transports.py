"""Byte transports to the board, behind one small interface, and the reconnecting link.

A transport moves bytes and nothing else: ``read(max_bytes, timeout) -> bytes`` (``b''`` on
timeout), ``write(data)``, ``close()``. Two backends are chosen by name: ``serial`` (pyserial,
any port or pyserial URL such as ``socket://host:port``) and ``simulator`` (the in-process
board); ``gateway.recording`` adds ``replay:FILE``. :class:`Link` wraps a transport factory and
turns a vanished port into "link down, retrying with backoff": it never raises out of ``read``
and never exits. A source that ends for good (:class:`LinkEndedError`: a recording played out)
leaves the link down without retrying.

This module must never decode frames; the pipeline does that with the sans-I/O decoder.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import serial

from gateway.errors import LinkEndedError, LinkError, LinkLostError, LinkOpenError

__all__ = [
    "Transport",
    "SerialTransport",
    "SimulatorTransport",
    "Link",
    "LinkStatus",
    "open_serial",
    "resolve_port",
    "is_port_glob",
]

log = logging.getLogger(__name__)


@runtime_checkable
class Transport(Protocol):
    """What every byte transport offers (the simulator's links have the same shape)."""

    def read(self, max_bytes: int, timeout: float) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class SerialTransport:
    """A pyserial port or URL, 8N1, opened exclusively by default.

    pyserial raises ``SerialException`` (not ``b''``) when the far end closes; that becomes
    :class:`LinkLostError`. ``read`` returns as soon as any byte is there, so latency is not
    bounded by the timeout.

    A local port (a tty, a pty) is opened and configured by pyserial, but read with one
    ``select`` and one ``os.read`` of everything waiting on its file descriptor: the same
    system calls pyserial's ``read`` makes, without its per-call set-up (pyserial needs two
    ``select`` calls, an ``ioctl`` and two reads to return "whatever is there"), which is a
    third of the gateway's link cost at 500 frames a second. The far end closing still raises
    :class:`LinkLostError`: an ``OSError`` from ``read``, or a descriptor that selects readable
    and returns nothing, as pyserial reports it. URL backends (``socket://``) use pyserial's
    ``read``.
    """

    def __init__(self, port: str, baud: int = 2_000_000, *, exclusive: bool = True) -> None:
        self.port = port
        self.baud = baud
        try:
            kwargs: dict[str, Any] = {
                "baudrate": baud,
                "bytesize": serial.EIGHTBITS,
                "parity": serial.PARITY_NONE,
                "stopbits": serial.STOPBITS_ONE,
                "timeout": 0.02,
                "write_timeout": 1.0,
            }
            self._url = "://" in port
            if not self._url:
                kwargs["exclusive"] = exclusive
            self._serial = serial.serial_for_url(port, **kwargs)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkOpenError(f"cannot open {port}: {exc}") from exc
        self._timeout = 0.02
        self._fd: int | None = None
        if not self._url:
            with contextlib.suppress(AttributeError, OSError, ValueError, TypeError):
                self._fd = int(self._serial.fileno())

    def read(self, max_bytes: int, timeout: float) -> bytes:
        if self._fd is not None:
            return self._read_fd(self._fd, max_bytes, timeout)
        try:
            if timeout != self._timeout:
                self._serial.timeout = timeout
                self._timeout = timeout
            first = self._serial.read(1)
            if not first or max_bytes <= 1:
                return first
            if self._url:
                # URL backends (socket://) report in_waiting as 0/1, not a count: take what is
                # there with a zero timeout instead.
                self._serial.timeout = 0
                rest = self._serial.read(max_bytes - 1)
                self._serial.timeout = self._timeout
                return first + rest
            waiting = self._serial.in_waiting
            if waiting:
                return first + self._serial.read(min(waiting, max_bytes - 1))
            return first
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial on a port closed under its feet.
            raise LinkLostError(f"{self.port}: {exc}") from exc

    def _read_fd(self, fd: int, max_bytes: int, timeout: float) -> bytes:
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not ready:
                return b""
            data = os.read(fd, max_bytes)
        except (InterruptedError, BlockingIOError):  # a signal; readable, then taken
            return b""
        except (OSError, ValueError) as exc:  # EIO: the far end (USB device, pty) is gone
            raise LinkLostError(f"{self.port}: {exc}") from exc
        if not data:
            raise LinkLostError(
                f"{self.port}: device reports readiness to read but returned no data "
                "(device disconnected?)"
            )
        return data

    def write(self, data: bytes) -> None:
        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(f"{self.port}: {exc}") from exc

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):  # a vanished port
            self._serial.close()

    def __repr__(self) -> str:
        return f"SerialTransport(port={self.port!r}, baud={self.baud})"


class SimulatorTransport:
    """The simulator's in-process link, with its errors translated to :class:`LinkLostError`."""

    def __init__(self, link: Transport, name: str = "simulator") -> None:
        self._link = link
        self.name = name

    def read(self, max_bytes: int, timeout: float) -> bytes:
        try:
            return self._link.read(max_bytes, timeout)
        except OSError as exc:  # simulator.errors.TransportError is an OSError
            raise LinkLostError(f"{self.name}: {exc}") from exc

    def write(self, data: bytes) -> None:
        try:
            self._link.write(data)
        except OSError as exc:
            raise LinkLostError(f"{self.name}: {exc}") from exc

    def close(self) -> None:
        self._link.close()

    def __repr__(self) -> str:
        return f"SimulatorTransport({self._link!r})"


PORT_GLOB_CHARS = "*?["


def is_port_glob(port: str) -> bool:
    """Whether ``port`` is a pattern (``/dev/ttyUSB*``) rather than one device or a URL."""
    return "://" not in port and any(c in port for c in PORT_GLOB_CHARS)


def resolve_port(port: str) -> list[str]:
    """The devices ``port`` names now, in the order they are tried.

    A pattern gives its matches, sorted; anything else gives itself. A stable name such as
    ``/dev/serial/by-id/usb-FTDI_...`` is a symlink udev points at whichever ``ttyUSBn`` the
    adapter got this time: opening the name follows it, so it needs nothing here.
    """
    if not is_port_glob(port):
        return [port]
    return sorted(glob.glob(os.path.expanduser(port)))


def open_serial(port: str, baud: int, exclusive: bool) -> Callable[[], Transport]:
    """A factory opening ``port`` each time it is called (the link calls it to reconnect).

    ``port`` is resolved again on every call, so a device that comes back under another name
    (``/dev/ttyUSB0`` -> ``/dev/ttyUSB1``) is found by a pattern that matches both; of several
    matches the first that opens is used (an exclusively opened one is skipped).
    """
    last_opened: list[str] = []

    def factory() -> Transport:
        candidates = resolve_port(port)
        if not candidates:
            raise LinkOpenError(f"no device matches {port}")
        problems: list[str] = []
        for path in candidates:
            try:
                transport = SerialTransport(path, baud, exclusive=exclusive)
            except LinkOpenError as exc:
                problems.append(str(exc))
                continue
            real = path if "://" in path else os.path.realpath(path)
            if (path != port or real != path) and last_opened != [real]:
                log.info("port %s: opened %s", port, path if real == path else f"{path} ({real})")
            last_opened[:] = [real]
            return transport
        raise LinkOpenError("; ".join(problems))

    return factory


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A snapshot of the link for health and stats."""

    up: bool
    name: str
    connects: int
    disconnects: int
    last_error: str | None
    down_since: float | None  # time.monotonic() when it went down
    bytes_in: int
    bytes_out: int
    ended: bool = False


class Link:
    """A transport that reopens itself: ``read`` never raises, it waits and retries.

    Backoff doubles from ``min_backoff_s`` to ``max_backoff_s`` while the port stays away.
    ``generation`` increases on every successful (re)open, so readers can reset state that
    does not survive a reconnect (the tick-to-time map).
    """

    def __init__(
        self,
        factory: Callable[[], Transport],
        name: str,
        *,
        min_backoff_s: float = 0.1,
        max_backoff_s: float = 2.0,
    ) -> None:
        self._factory = factory
        self.name = name
        self._min_backoff = min_backoff_s
        self._max_backoff = max_backoff_s
        self._backoff = min_backoff_s
        self._transport: Transport | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._next_attempt = 0.0
        self.generation = 0
        self.connects = 0
        self.disconnects = 0
        self.last_error: str | None = None
        self.down_since: float | None = time.monotonic()
        self.bytes_in = 0
        self.bytes_out = 0
        self.ended = False  # the source ended for good (LinkEndedError): no more retries

    @property
    def up(self) -> bool:
        return self._transport is not None

    def status(self) -> LinkStatus:
        return LinkStatus(
            up=self.up,
            name=self.name,
            connects=self.connects,
            disconnects=self.disconnects,
            last_error=self.last_error,
            down_since=self.down_since,
            bytes_in=self.bytes_in,
            bytes_out=self.bytes_out,
            ended=self.ended,
        )

    def _ensure_open(self, timeout: float) -> Transport | None:
        transport = self._transport
        if transport is not None:
            return transport
        if self.ended:
            self._closed.wait(timeout)
            return None
        now = time.monotonic()
        if now < self._next_attempt:
            self._closed.wait(min(timeout, self._next_attempt - now))
            return None
        try:
            transport = self._factory()
        except LinkEndedError as exc:
            self._end(str(exc))
            return None
        except LinkError as exc:
            self._note_failure(str(exc), first=self.last_error != str(exc))
            return None
        with self._lock:
            self._transport = transport
        self._backoff = self._min_backoff
        self.generation += 1
        self.connects += 1
        self.down_since = None
        log.info("link %s up (connect #%d)", self.name, self.connects)
        return transport

    def _note_failure(self, message: str, *, first: bool) -> None:
        self.last_error = message
        self._next_attempt = time.monotonic() + self._backoff
        if first:
            log.warning(
                "link %s: %s; retrying every <= %.1f s", self.name, message, self._max_backoff
            )
        self._backoff = min(self._backoff * 2.0, self._max_backoff)

    def _end(self, message: str) -> None:
        self.ended = True
        self.last_error = message
        log.warning("link %s down for good: %s", self.name, message)

    def _drop(self, transport: Transport, exc: Exception) -> None:
        with self._lock:
            if self._transport is transport:
                self._transport = None
                self.disconnects += 1
                self.down_since = time.monotonic()
        transport.close()
        if isinstance(exc, LinkEndedError):
            self._end(str(exc))
            return
        log.warning("link %s down: %s", self.name, exc)
        self._note_failure(str(exc), first=False)

    def read(self, max_bytes: int = 4096, timeout: float = 0.02) -> bytes:
        """Bytes from the board, ``b''`` on timeout or while the link is down."""
        if self._closed.is_set():
            return b""
        transport = self._ensure_open(timeout)
        if transport is None:
            return b""
        try:
            data = transport.read(max_bytes, timeout)
        except LinkError as exc:
            self._drop(transport, exc)
            return b""
        self.bytes_in += len(data)
        return data

    def write(self, data: bytes) -> None:
        """Send bytes; raises :class:`LinkLostError` when the link is down."""
        transport = self._transport
        if transport is None:
            raise LinkLostError(f"link {self.name} is down")
        try:
            transport.write(data)
        except LinkError as exc:
            self._drop(transport, exc)
            raise
        self.bytes_out += len(data)

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"Link(name={self.name!r}, up={self.up}, connects={self.connects}, "
            f"disconnects={self.disconnects}, bytes_in={self.bytes_in}, ended={self.ended})"
        )
