"""The one command sender: every byte to the board goes through here.

One thread owns the protocol encoder (so sequence numbers are never shared between writers),
sends queued commands, matches the board's acks to them by sequence number, resends a command
whose ack does not come within its timeout (with a new sequence number), and after the last
retry reports it as failed through its future. It also sends the heartbeat at a fixed rate;
heartbeats are acked too but never retried (the next one is on its way).

A command submitted with ``renew`` is sent again, renewed, when the board refuses it for a
reason the caller can cure with fresher data (the realign action: a reference older than the
board's history, docs/gateway.md "Pointing feedback"); each renewal uses up one retry.

Acks reach the sender from the reader thread through :meth:`CommandSender.on_ack`, which only
enqueues. Callers get a ``concurrent.futures.Future``; asyncio code awaits it with
``asyncio.wrap_future``. This module must never block the reader.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass, field

from gateway.errors import (
    CommandFailedError,
    CommandRejectedError,
    CommandTimeoutError,
    LinkError,
)
from gateway.events import nack_remedy
from protocol import Encoder
from protocol.messages import Ack, Command, Heartbeat, NackReason

__all__ = ["CommandSender", "CommandOutcome", "CommandCounters", "Renewal"]

log = logging.getLogger(__name__)

UNACKED_LOG_INTERVAL_S = 60.0  # one "no ack" warning per command type per this many seconds
# a periodic command (the pointing feedback's: the next one supersedes it) warns only when
# none of its type has been acked for this long; one lost on a busy host is only counted
PERIODIC_SILENCE_S = 10.0

_STOP = object()

# Given the nack of a command, the command to send in its place (a retry), or None to report
# the nack. Called on the sender thread: it must be quick and must not block.
Renewal = Callable[[Ack], Command | None]


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """A command the board acknowledged."""

    command: Command
    attempts: int
    ack: Ack
    rtt_s: float  # from the last send to its ack


@dataclass(slots=True)
class CommandCounters:
    submitted: int = 0
    sent: int = 0
    acked: int = 0
    nacked: int = 0
    retries: int = 0
    failed: int = 0
    heartbeats: int = 0
    heartbeat_acks: int = 0
    unmatched_acks: int = 0
    renewed: int = 0  # nacked commands sent again in a renewed form (``renew``)
    refused: int = 0
    write_errors: int = 0
    unsendable: int = 0  # commands the encoder or the link refused outright (not retried)
    sender_errors: int = 0  # unexpected exceptions the sender thread survived


@dataclass(slots=True)
class _Pending:
    command: Command
    future: Future[CommandOutcome]
    retries_left: int
    timeout_s: float
    attempts: int = 0
    sent_at: float = 0.0
    deadline: float = 0.0
    seq: int | None = None
    on_outcome: list[Callable[[CommandOutcome], None]] = field(default_factory=list)
    periodic: bool = False
    renew: Renewal | None = None
    renewals: int = 0


class CommandSender:
    """Sends commands with ack tracking, timeouts and retries, plus a fixed-rate heartbeat.

    ``write`` is the link's write (raises ``LinkError`` while the link is down: the attempt
    then counts, and the command is retried after its timeout like a lost frame).
    ``refuse_reason`` set (a replayed recording: nobody to send to) makes every command fail at
    once with :class:`CommandFailedError` saying so, and stops the heartbeat.
    """

    def __init__(
        self,
        write: Callable[[bytes], None],
        *,
        ack_timeout_s: float = 0.25,
        retries: int = 3,
        heartbeat_hz: float = 10.0,
        encoder: Encoder | None = None,
        link_up: Callable[[], bool] | None = None,
        refuse_reason: str | None = None,
    ) -> None:
        self._write = write
        self.refuse_reason = refuse_reason
        self._link_up = link_up
        self._encoder = encoder or Encoder()
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.heartbeat_hz = heartbeat_hz
        self._inbox: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._pending: dict[int, _Pending] = {}
        self._heartbeats: dict[int, float] = {}
        self._heartbeat_counter = 0
        self.counters = CommandCounters()
        self.last_heartbeat_ack: float | None = None
        self._thread: threading.Thread | None = None
        # per command type: (monotonic s of the last warning, failures not logged since)
        self._unacked_log: dict[str, tuple[float, int]] = {}
        # per periodic command type: monotonic s of its last ack (or first submission), and
        # the types whose silence has been warned about
        self._periodic_acked: dict[str, float] = {}
        self._periodic_silent: set[str] = set()

    # --- called from any thread -----------------------------------------------------------

    def submit(
        self,
        command: Command,
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
        periodic: bool = False,
        renew: Renewal | None = None,
    ) -> Future[CommandOutcome]:
        """Queue a command; the future resolves on its ack or fails after the last retry.

        periodic: the next command of its type supersedes this one (the pointing feedback's
        references, drift and calibration): an unacked one is counted in ``failed`` and only
        a silence of :data:`PERIODIC_SILENCE_S` without any ack of its type is a WARNING.
        renew: on a nack, while retries are left, ``renew(ack)`` may return a command to send
        instead (one retry used up, the same timeout). None from it, or a nack with no retry
        left, fails the future with :class:`CommandRejectedError` (its ``reason`` the nack's).
        """
        future: Future[CommandOutcome] = Future()
        if self.refuse_reason is not None:
            self.counters.refused += 1
            if self.counters.refused <= 3 or self.counters.refused % 100 == 0:
                log.info("command %s not sent: %s", type(command).__name__, self.refuse_reason)
            future.set_exception(CommandFailedError(self.refuse_reason))
            return future
        if self._thread is None or not self._thread.is_alive():
            future.set_exception(CommandFailedError("the command sender is not running"))
            return future
        pending = _Pending(
            command=command,
            future=future,
            retries_left=self.retries if retries is None else retries,
            timeout_s=self.ack_timeout_s if timeout_s is None else timeout_s,
            periodic=periodic,
            renew=renew,
        )
        if periodic:
            self._periodic_acked.setdefault(type(command).__name__, time.monotonic())
        self.counters.submitted += 1
        self._inbox.put(pending)
        return future

    def on_ack(self, ack: Ack) -> None:
        """Hand over an ack decoded by the reader (never blocks)."""
        self._inbox.put((ack, time.monotonic()))

    @property
    def in_flight(self) -> int:
        return len(self._pending)

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="stabplat-commands", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is None:
            return
        self._inbox.put(_STOP)
        self._thread.join(timeout=2.0)
        self._thread = None

    def __enter__(self) -> CommandSender:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the sender thread -------------------------------------------------------------------

    def _run(self) -> None:
        next_heartbeat = time.monotonic()
        try:
            while True:
                try:
                    now = time.monotonic()
                    if now >= next_heartbeat:
                        period = 1.0 / self.heartbeat_hz
                        next_heartbeat += period
                        if next_heartbeat < now:  # fell behind (suspended): do not burst
                            next_heartbeat = now + period
                        self._send_heartbeat(now)
                    self._expire(now)
                    wake = min([next_heartbeat] + [p.deadline for p in self._pending.values()])
                    try:
                        item = self._inbox.get(timeout=max(0.0, wake - time.monotonic()))
                    except queue.Empty:
                        continue
                    if item is _STOP:
                        break
                    if isinstance(item, _Pending):
                        self._send(item)
                    elif isinstance(item, tuple):
                        self._match(*item)
                except Exception:  # a bug must not end the heartbeat (the board would drop out)
                    self.counters.sender_errors += 1
                    if self.counters.sender_errors <= 3 or self.counters.sender_errors % 100 == 0:
                        log.exception(
                            "command sender: unexpected error (%d so far); carrying on",
                            self.counters.sender_errors,
                        )
                    time.sleep(0.001)  # never spin on an error that repeats
        finally:
            for pending in self._pending.values():
                _fail(pending.future, CommandFailedError("the gateway is stopping"))
            self._pending.clear()

    def _encode_write(self, command: Command) -> int | None:
        """Send ``command``; its seq, or ``None`` when the link is down (retried later).

        Anything else that goes wrong (a value the wire cannot carry, a transport's own bug)
        raises :class:`CommandFailedError`: retrying would only fail the same way.
        """
        try:
            data = self._encoder.encode(command)
        except Exception as exc:  # EncodeError, or a malformed message object
            raise CommandFailedError(
                f"{type(command).__name__} cannot be encoded for the board: {exc}"
            ) from exc
        seq = self._encoder.last_seq
        try:
            self._write(data)
        except LinkError:
            self.counters.write_errors += 1
            return None
        except Exception as exc:
            self.counters.write_errors += 1
            raise CommandFailedError(
                f"{type(command).__name__} could not be written to the link: {exc}"
            ) from exc
        self.counters.sent += 1
        return seq

    def _send(self, pending: _Pending) -> None:
        if pending.attempts:
            self.counters.retries += 1
        pending.attempts += 1
        if pending.seq is not None:
            self._pending.pop(pending.seq, None)
            pending.seq = None
        try:
            seq = self._encode_write(pending.command)
        except CommandFailedError as exc:
            self.counters.unsendable += 1
            self.counters.failed += 1
            log.warning("command not sent: %s", exc)
            _fail(pending.future, exc)
            return
        now = time.monotonic()
        pending.sent_at = now
        pending.deadline = now + pending.timeout_s
        # A failed write keeps a placeholder key so the deadline still drives the retry.
        pending.seq = seq if seq is not None else -(id(pending))
        self._pending[pending.seq] = pending

    def _send_heartbeat(self, now: float) -> None:
        if self.refuse_reason is not None:
            return
        if self._link_up is not None and not self._link_up():
            return  # nobody to keep alive; the board's own timeout takes over
        self._heartbeat_counter = (self._heartbeat_counter + 1) & 0xFFFFFFFF
        self.counters.heartbeats += 1
        try:
            seq = self._encode_write(Heartbeat(counter=self._heartbeat_counter))
        except CommandFailedError as exc:  # the next one is on its way
            self.counters.unsendable += 1
            if self.counters.unsendable <= 3:
                log.warning("heartbeat not sent: %s", exc)
            return
        if seq is not None:
            self._heartbeats[seq] = now
            if len(self._heartbeats) > 64:  # unanswered ones: forget the oldest
                self._heartbeats.pop(next(iter(self._heartbeats)))

    def _warn_unacked(self, pending: _Pending, now: float) -> None:
        """A WARNING for an unacked command, at most one per command type a minute (the
        feedback's references go five times a second: a slow host or link would otherwise
        flood the log); the ones left out are counted into the next warning."""
        name = type(pending.command).__name__
        last, quiet = self._unacked_log.get(name, (-float("inf"), 0))
        if now - last < UNACKED_LOG_INTERVAL_S:
            self._unacked_log[name] = (last, quiet + 1)
            return
        self._unacked_log[name] = (now, 0)
        more = f" ({quiet} more {name} unacked since the last warning)" if quiet else ""
        log.warning(
            "command %s failed: no ack after %d attempts%s", pending.command, pending.attempts,
            more,
        )

    def _warn_periodic_silence(self, pending: _Pending, now: float) -> None:
        """One WARNING when a periodic command type has gone unacked for PERIODIC_SILENCE_S
        (and one INFO when its acks come back): a single lost one is not news."""
        name = type(pending.command).__name__
        silent_s = now - self._periodic_acked.get(name, now)
        if silent_s >= PERIODIC_SILENCE_S and name not in self._periodic_silent:
            self._periodic_silent.add(name)
            log.warning(
                "no %s acked by the board for %.0f s (%d commands unacked in all): the "
                "pointing feedback is not reaching it and the board stabilises on its own "
                "gyros meanwhile; check the link and the host's load", name, silent_s,
                self.counters.failed,
            )

    def _expire(self, now: float) -> None:
        for pending in [p for p in self._pending.values() if p.deadline <= now]:
            if pending.retries_left > 0:
                pending.retries_left -= 1
                self._send(pending)
                continue
            if pending.seq is not None:
                self._pending.pop(pending.seq, None)
            self.counters.failed += 1
            if pending.periodic:
                self._warn_periodic_silence(pending, now)
            else:
                self._warn_unacked(pending, now)
            _fail(
                pending.future,
                CommandTimeoutError(
                    f"{type(pending.command).__name__}: no ack after {pending.attempts} attempts"
                ),
            )

    def _match(self, ack: Ack, received: float) -> None:
        sent = self._heartbeats.pop(ack.command_seq, None)
        if sent is not None:
            self.counters.heartbeat_acks += 1
            self.last_heartbeat_ack = received
            return
        pending = self._pending.pop(ack.command_seq, None)
        if pending is None:
            self.counters.unmatched_acks += 1  # a late ack for a command already resent
            return
        if pending.periodic:
            name = type(pending.command).__name__
            self._periodic_acked[name] = received
            if name in self._periodic_silent:
                self._periodic_silent.discard(name)
                log.info("%s acked by the board again", name)
        if ack.ok:
            self.counters.acked += 1
            outcome = CommandOutcome(
                pending.command, pending.attempts, ack, received - pending.sent_at
            )
            # A caller may have cancelled it (a REST client that went away).
            with contextlib.suppress(InvalidStateError):
                pending.future.set_result(outcome)
        else:
            self.counters.nacked += 1
            if self._renew(pending, ack):
                return
            reason = ack.reason.name if isinstance(ack.reason, NackReason) else str(ack.reason)
            remedy = nack_remedy(ack.reason)
            _fail(
                pending.future,
                CommandRejectedError(
                    f"{type(pending.command).__name__} refused by the board: {reason}"
                    + (f"; {remedy}" if remedy else "")
                    + (f" (after {pending.renewals} renewals)" if pending.renewals else ""),
                    reason=ack.reason,
                ),
            )

    def _renew(self, pending: _Pending, ack: Ack) -> bool:
        """Send the renewed command of a nacked one (a retry); False when there is none."""
        renew = pending.renew
        if renew is None or pending.retries_left <= 0 or pending.future.done():
            return False
        try:
            command = renew(ack)
        except Exception:  # the caller's bug: report the nack rather than lose the future
            log.exception("renewing %s after its nack failed", type(pending.command).__name__)
            return False
        if command is None:
            return False
        self.counters.renewed += 1
        pending.retries_left -= 1
        pending.renewals += 1
        pending.command = command
        self._send(pending)
        return True

    def __repr__(self) -> str:
        c = self.counters
        return (
            f"CommandSender(in_flight={self.in_flight}, sent={c.sent}, acked={c.acked}, "
            f"retries={c.retries}, failed={c.failed}, heartbeats={c.heartbeats})"
        )


def _fail(future: Future[CommandOutcome], exc: BaseException) -> None:
    """Fail ``future`` unless it is already done (cancelled by a caller that went away)."""
    with contextlib.suppress(InvalidStateError):
        future.set_exception(exc)
