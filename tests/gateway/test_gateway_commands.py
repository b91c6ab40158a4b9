"""The command sender: acks matched by sequence number, retries, failure, heartbeat rate."""

from __future__ import annotations

import threading
import time

import pytest
from gateway_fakes import FakeBoard

from gateway.commands import CommandSender
from gateway.errors import (
    CommandFailedError,
    CommandRejectedError,
    CommandTimeoutError,
    LinkLostError,
)
from protocol import Decoder, ModeAction, ModeCommand, Setpoint, SetpointMode
from protocol.messages import Ack, AckResult, Heartbeat, NackReason


class Wire:
    """The sender's write end, decoding what it writes; answers through ``sender.on_ack``."""

    def __init__(self, answer: str = "ack") -> None:
        self.decoder = Decoder()
        self.answer = answer
        self.sender: CommandSender | None = None
        self.received: list[object] = []
        self.down = False
        self.lock = threading.Lock()

    def write(self, data: bytes) -> None:
        if self.down:
            raise LinkLostError("down")
        with self.lock:
            msgs = self.decoder.feed(data)
        for msg in msgs:
            self.received.append(msg)
            assert self.sender is not None
            if self.answer == "ack" or (self.answer == "nack" and isinstance(msg, Heartbeat)):
                self.sender.on_ack(Ack(command_type=0x81, command_seq=msg.seq))
            elif self.answer == "nack":
                self.sender.on_ack(
                    Ack(0x81, msg.seq, result=AckResult.NACK, reason=NackReason.NOT_ARMED)
                )

    def commands(self) -> list[object]:
        return [m for m in self.received if not isinstance(m, Heartbeat)]


def _sender(wire: Wire, **kw: float) -> CommandSender:
    sender = CommandSender(wire.write, **kw)  # type: ignore[arg-type]
    wire.sender = sender
    return sender


def test_acked_command_resolves_once() -> None:
    wire = Wire("ack")
    with _sender(wire, heartbeat_hz=1.0) as sender:
        outcome = sender.submit(ModeCommand(ModeAction.ARM)).result(timeout=2)
    assert outcome.attempts == 1 and outcome.ack.ok
    assert len(wire.commands()) == 1
    assert sender.counters.acked == 1 and sender.counters.retries == 0


def test_unacked_command_is_retried_then_fails() -> None:
    wire = Wire("silent")
    with _sender(wire, ack_timeout_s=0.05, retries=2, heartbeat_hz=1.0) as sender:
        future = sender.submit(Setpoint(SetpointMode.NEUTRAL))
        with pytest.raises(CommandTimeoutError, match="3 attempts"):
            future.result(timeout=3)
    sent = wire.commands()
    assert len(sent) == 3  # first try + 2 retries, each with its own sequence number
    assert len({m.seq for m in sent}) == 3  # type: ignore[attr-defined]
    assert sender.counters.failed == 1 and sender.counters.retries == 2


def test_unacked_commands_warn_once_a_minute_per_type_and_all_count(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Five references a second unacked on a slow link: one WARNING, every failure counted."""
    wire = Wire("silent")
    with (
        caplog.at_level("WARNING", logger="gateway.commands"),
        _sender(wire, ack_timeout_s=0.02, retries=0, heartbeat_hz=1.0) as sender,
    ):
        futures = [sender.submit(Setpoint(SetpointMode.NEUTRAL)) for _ in range(5)]
        for future in futures:
            with pytest.raises(CommandTimeoutError):
                future.result(timeout=3)
        sender.submit(ModeCommand(ModeAction.ARM))  # another type: its own first warning
        deadline = time.monotonic() + 3
        while sender.counters.failed < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert sender.counters.failed == 6
    unacked = [r.getMessage() for r in caplog.records if "no ack after" in r.getMessage()]
    assert len(unacked) == 2, unacked
    assert "Setpoint" in unacked[0] and "ModeCommand" in unacked[1]


def test_a_periodic_command_warns_only_when_its_type_goes_unacked_for_a_while(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The pointing feedback on a busy host: one lost reference is counted, not warned about;
    a silence of PERIODIC_SILENCE_S is one WARNING, and the acks coming back one INFO."""
    from gateway import commands
    from protocol import DriftCorrection

    monkeypatch.setattr(commands, "PERIODIC_SILENCE_S", 0.4)
    wire = Wire("silent")
    with (
        caplog.at_level("INFO", logger="gateway.commands"),
        _sender(wire, ack_timeout_s=0.02, retries=0, heartbeat_hz=1.0) as sender,
    ):
        def unacked(n: int) -> None:
            for _ in range(n):
                with pytest.raises(CommandTimeoutError):
                    sender.submit(DriftCorrection((0.0, 0.0, 0.0)), periodic=True).result(3)

        unacked(3)  # well within the silence allowed
        assert not [r for r in caplog.records if r.levelname == "WARNING"]
        time.sleep(0.45)
        unacked(3)
        warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
        assert len(warnings) == 1 and "no DriftCorrection acked" in warnings[0], warnings
        wire.answer = "ack"
        sender.submit(DriftCorrection((0.0, 0.0, 0.0)), periodic=True).result(3)
        assert any("acked by the board again" in r.getMessage() for r in caplog.records)
    assert sender.counters.failed == 6


def test_nack_fails_without_retry() -> None:
    wire = Wire("nack")
    with (
        _sender(wire, ack_timeout_s=0.05, retries=3, heartbeat_hz=1.0) as sender,
        pytest.raises(CommandRejectedError, match="NOT_ARMED"),
    ):
        sender.submit(Setpoint(SetpointMode.ANGLE)).result(timeout=2)
    assert len(wire.commands()) == 1


def test_link_down_counts_attempts_and_fails() -> None:
    wire = Wire("ack")
    wire.down = True
    with (
        _sender(wire, ack_timeout_s=0.03, retries=1, heartbeat_hz=1.0) as sender,
        pytest.raises(CommandTimeoutError),
    ):
        sender.submit(ModeCommand(ModeAction.DISARM)).result(timeout=2)
    assert sender.counters.write_errors >= 2


def test_heartbeat_goes_out_at_a_fixed_rate() -> None:
    wire = Wire("ack")
    with _sender(wire, heartbeat_hz=20.0) as sender:
        time.sleep(1.0)
    beats = [m for m in wire.received if isinstance(m, Heartbeat)]
    assert 15 <= len(beats) <= 25
    counters = [b.counter for b in beats]
    assert counters == sorted(counters) and len(set(counters)) == len(counters)
    assert sender.counters.heartbeat_acks >= 15


def test_fake_board_acks_through_real_bytes() -> None:
    board = FakeBoard()
    sender = CommandSender(board.write, heartbeat_hz=1.0)
    decoder = Decoder()
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            for msg in decoder.feed(board.read(4096, 0.01)):
                if isinstance(msg, Ack):
                    sender.on_ack(msg)

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    try:
        with sender:
            assert sender.submit(ModeCommand(ModeAction.ARM)).result(timeout=2).attempts == 1
    finally:
        stop.set()
        t.join()


def _beats(wire: Wire) -> int:
    return sum(isinstance(m, Heartbeat) for m in wire.received)


def test_a_command_the_wire_cannot_carry_fails_and_the_heartbeat_goes_on() -> None:
    # ttl 66 s does not fit the u16 of milliseconds: the encoder refuses it.
    wire = Wire("ack")
    with _sender(wire, heartbeat_hz=50.0) as sender:
        future = sender.submit(Setpoint(SetpointMode.NEUTRAL, ttl_ms=66_000))
        with pytest.raises(CommandFailedError, match="cannot be encoded"):
            future.result(timeout=2)
        before = _beats(wire)
        time.sleep(0.3)
        assert _beats(wire) >= before + 5  # still beating
        assert sender.submit(ModeCommand(ModeAction.ARM)).result(timeout=2).attempts == 1
    assert sender.counters.unsendable == 1 and sender.counters.failed == 1


def test_the_sender_survives_a_write_that_raises_anything() -> None:
    class Broken(Wire):
        def write(self, data: bytes) -> None:
            if any(isinstance(m, ModeCommand) for m in Decoder().feed(data)):
                raise RuntimeError("driver bug")
            super().write(data)

    wire = Broken("ack")
    with _sender(wire, heartbeat_hz=50.0) as sender:
        with pytest.raises(CommandFailedError, match="driver bug"):
            sender.submit(ModeCommand(ModeAction.ARM)).result(timeout=2)
        before = _beats(wire)
        time.sleep(0.3)
        assert _beats(wire) >= before + 5
        assert sender.submit(Setpoint(SetpointMode.NEUTRAL)).result(timeout=2).ack.ok


def test_an_ack_for_a_cancelled_command_does_not_end_the_sender() -> None:
    # A REST client that goes away cancels its future; the board's ack comes anyway.
    wire = Wire("silent")
    with _sender(wire, ack_timeout_s=5.0, heartbeat_hz=50.0) as sender:
        future = sender.submit(ModeCommand(ModeAction.ARM))
        sent = wait_until(lambda: wire.commands())
        assert future.cancel()
        sender.on_ack(Ack(command_type=0x86, command_seq=sent[0].seq))  # type: ignore[attr-defined]
        time.sleep(0.1)
        wire.answer = "ack"
        assert sender.submit(ModeCommand(ModeAction.DISARM)).result(timeout=2).attempts == 1
        before = _beats(wire)
        time.sleep(0.3)
        assert _beats(wire) >= before + 5
    assert sender.counters.sender_errors == 0


def wait_until(predicate, timeout: float = 2.0):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.01)
    return value
