"""Moving the emulated board's bytes: in-process, over a pseudo-terminal, over TCP.

`InProcessLink` is a host-side transport (`read(max_bytes, timeout)`, `write(data)`, `close()`)
with the board behind it: paced to real time by a background thread, or stepped on demand
(`realtime=False`, for fast tests). `PtyServer` and `TcpServer` put the board behind a device
that any serial program opens: a pty path for pyserial's `serial.Serial(path)`, a TCP port for
`serial.serial_for_url("socket://127.0.0.1:PORT")`. Live pacing wakes when the wall clock
completes the next telemetry frame (every 2 ms at 5 kHz with batches of 10, as the real board's
UART sends them) and steps the board by the samples due, so a frame leaves as soon as its last
sample is taken and the CPU cost is one vectorised batch per wake-up, not a per-sample loop.
After a stall it catches up in one burst of at most ``_MAX_CATCH_UP_S`` and at most 0.4 of
the board's heartbeat timeout, and skips the rest: the host's heartbeats were stalled with the
board, and a longer burst would latch HEARTBEAT_LOST for a silence a real board would not have
seen. No protocol logic lives here.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import socket
import threading
import time
import tty
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import Self

from simulator.board import Board
from simulator.errors import LinkClosedError, TransportError

__all__ = ["InProcessLink", "PtyServer", "TcpServer"]

_MAX_WAIT_S = 0.01  # longest sleep of a live loop (low sample rates: commands still answered)
_WAKE_LATE_S = 20e-6  # wake this much after a frame's last sample, so the clock says it is due
_MAX_BUFFER = 1 << 20  # bytes held for a reader that does not read (then the oldest go)
_MAX_CATCH_UP_S = 0.5  # after a stall, skip rather than burst more than this
# ... and never more than this share of the heartbeat timeout: the host's heartbeats were
# stalled with the board (one process, or one starved machine), and a burst that long would
# read as the host's silence, which a real board, which does not stall, would not have seen
_CATCH_UP_HEARTBEAT_SHARE = 0.4


class _Paced:
    """Steps a board to the wall clock: each `tick()` returns the bytes of the samples due.

    The board numbers its frames as it encodes them; `emit` (when given) puts them on the line
    while the lock is still held, so frames leave in the order of their sequence numbers even
    when a host write (whose Ack takes the next number) races the pacing thread
    (docs/protocol.md §4: one counter, assigned at send, under one lock).
    """

    def __init__(self, board: Board, emit: Callable[[bytes], None] | None = None) -> None:
        self.board = board
        self.lock = threading.Lock()
        self._emit = emit
        self._t0 = time.monotonic()
        self._done = 0
        self._rate = board.rate_hz

    def _out(self, data: bytes) -> bytes:
        if self._emit is not None:
            self._emit(data)
            return b""
        return data

    def tick(self) -> bytes:
        with self.lock:
            if self.board.rate_hz != self._rate:  # SAMPLE_RATE_HZ changed: new time base
                self._t0, self._done, self._rate = time.monotonic(), 0, self.board.rate_hz
            due = int((time.monotonic() - self._t0) * self.board.rate_hz) - self._done
            cap_s = min(
                _MAX_CATCH_UP_S,
                _CATCH_UP_HEARTBEAT_SHARE * self.board.heartbeat_timeout_ms / 1000.0,
            )
            limit = int(cap_s * self.board.rate_hz)
            if due > limit:  # the process stalled: drop the backlog, like a board reset clock
                self._done += due - limit
                due = limit
            if due <= 0:
                return self._out(self.board.take_output())
            self._done += due
            return self._out(self.board.step(due))

    def step(self, n_samples: int) -> bytes:
        """Advance the board by n_samples now (the on-demand link), under the same lock."""
        with self.lock:
            return self._out(self.board.step(n_samples))

    def next_wake(self) -> float:
        """time.monotonic() at which the next telemetry frame is complete (at most
        ``_MAX_WAIT_S`` from now)."""
        with self.lock:
            due = self._t0 + (self._done + self.board.samples_to_next_frame) / self._rate
        return min(due + _WAKE_LATE_S, time.monotonic() + _MAX_WAIT_S)

    def receive(self, data: bytes) -> bytes:
        with self.lock:
            self.board.receive(data)
            return self._out(self.board.take_output())


class _Context(ABC):
    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @abstractmethod
    def close(self) -> None:
        """Release the resource; idempotent."""


class InProcessLink(_Context):
    """The board as a host-side transport in this process.

    realtime=True: a background thread runs the board paced to real time and buffers its
    output (at most 1 MiB; older bytes are dropped, as a UART overruns). realtime=False: no
    thread; `read` steps the board by `chunk_samples` whenever it has nothing to return.
    """

    def __init__(self, board: Board, realtime: bool = True, chunk_samples: int = 100) -> None:
        self.board = board
        self.realtime = realtime
        self.chunk_samples = max(1, int(chunk_samples))
        self._buf = bytearray()
        self._cond = threading.Condition()
        self._closed = False
        self._paced = _Paced(board, emit=self._push)
        self.bytes_dropped = 0
        self._thread: threading.Thread | None = None
        if realtime:
            self._thread = threading.Thread(target=self._run, name="sim-inprocess", daemon=True)
            self._thread.start()

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("realtime" if self.realtime else "on-demand")
        return f"InProcessLink({state}, buffered={len(self._buf)}, board={self.board!r})"

    def _push(self, data: bytes) -> None:
        if not data:
            return
        with self._cond:
            self._buf += data
            extra = len(self._buf) - _MAX_BUFFER
            if extra > 0:
                del self._buf[:extra]
                self.bytes_dropped += extra
            self._cond.notify_all()

    def _run(self) -> None:
        while not self._closed:
            self._paced.tick()  # pushed under the pacer's lock, in seq order
            time.sleep(max(0.0, self._paced.next_wake() - time.monotonic()))

    def read(self, max_bytes: int, timeout: float) -> bytes:
        """Up to max_bytes of board output; waits up to timeout s for the first byte."""
        if self._closed:
            raise LinkClosedError("InProcessLink is closed")
        if not self.realtime and not self._buf:
            self._paced.step(self.chunk_samples)
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while not self._buf and not self._closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            out = bytes(self._buf[:max_bytes])
            del self._buf[: len(out)]
        return out

    def write(self, data: bytes) -> None:
        """Host->board bytes; the acks they cause are readable at once."""
        if self._closed:
            raise LinkClosedError("InProcessLink is closed")
        self._paced.receive(bytes(data))  # the acks are pushed under the pacer's lock

    def close(self) -> None:
        self._closed = True
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


class _Server(_Context):
    """A paced board behind a byte device, served by one background thread."""

    def __init__(self, board: Board) -> None:
        self.board = board
        self._paced = _Paced(board)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=type(self).__name__, daemon=True)
        self.bytes_dropped = 0

    def start(self) -> Self:
        self._thread.start()
        return self

    @abstractmethod
    def _serve(self) -> None:
        """The server thread's loop, until close()."""

    def serve_forever(self) -> None:
        """Block until close() (or Ctrl-C in the caller)."""
        while not self._stop.wait(0.2):
            pass

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


class PtyServer(_Server):
    """The board behind a pseudo-terminal: open `.path` with any serial program.

    The server keeps its own handle on the terminal side, so a client may close and reopen the
    path at will; while nobody reads, output that does not fit the pty buffer is dropped.
    """

    def __init__(self, board: Board) -> None:
        super().__init__(board)
        try:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.path = os.ttyname(self._slave)
        except OSError as exc:
            raise TransportError(f"cannot create a pseudo-terminal: {exc}") from exc
        self.start()

    def __repr__(self) -> str:
        return f"PtyServer(path={self.path!r}, board={self.board!r})"

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                self.bytes_dropped += len(view)  # nobody reading: the pty buffer is full
                return
            except OSError:
                return
            view = view[n:]

    def _serve(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            wait = max(0.0, next_tick - time.monotonic())
            try:
                ready, _, _ = select.select([self._master], [], [], wait)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        return
                    data = b""
                if data:
                    self._write(self._paced.receive(data))
            if time.monotonic() >= next_tick:
                self._write(self._paced.tick())
                next_tick = self._paced.next_wake()

    def close(self) -> None:
        super().close()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class TcpServer(_Server):
    """The board behind a TCP port (one client at a time; a new client replaces the old).

    `.port` is the bound port (port=0 picks a free one); pyserial reaches it with
    `serial.serial_for_url(f"socket://{host}:{port}")`. The board keeps running between clients.
    """

    def __init__(self, board: Board, host: str = "127.0.0.1", port: int = 0) -> None:
        super().__init__(board)
        try:
            self._listener = socket.create_server((host, port))
        except OSError as exc:
            raise TransportError(f"cannot listen on {host}:{port}: {exc}") from exc
        self._listener.setblocking(False)
        self.host = host
        self.port = int(self._listener.getsockname()[1])
        self._client: socket.socket | None = None
        self.start()

    def __repr__(self) -> str:
        return f"TcpServer({self.host}:{self.port}, client={self._client is not None})"

    def _drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
            self._client = None

    def _send(self, data: bytes) -> None:
        if not data or self._client is None:
            return
        try:
            self._client.sendall(data)
        except (BlockingIOError, TimeoutError):
            self.bytes_dropped += len(data)
        except OSError:
            self._drop_client()

    def _serve(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            wait = max(0.0, next_tick - time.monotonic())
            watch: list[socket.socket] = [self._listener]
            if self._client is not None:
                watch.append(self._client)
            try:
                ready, _, _ = select.select(watch, [], [], wait)
            except (OSError, ValueError):
                return
            if self._listener in ready:
                try:
                    conn, _ = self._listener.accept()
                except OSError:
                    conn = None
                if conn is not None:
                    self._drop_client()
                    conn.settimeout(0.5)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self._client = conn
            if self._client is not None and self._client in ready:
                try:
                    data = self._client.recv(4096)
                except OSError:
                    data = b""
                if data:
                    self._send(self._paced.receive(data))
                else:
                    self._drop_client()
            if time.monotonic() >= next_tick:
                self._send(self._paced.tick())
                next_tick = self._paced.next_wake()

    def close(self) -> None:
        super().close()
        self._drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()
