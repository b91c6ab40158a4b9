"""The in-process link numbers its frames in the order it sends them (docs/protocol.md §4).

A reader steps the board faster than real time while a second thread writes commands at the
gateway's rates (10 heartbeats and 50 setpoints per second of board time). Every Ack takes the
board's next sequence number in the writer's thread; before the fix the pacing thread could
push a telemetry frame numbered earlier after it, which the host counted as 65 535 lost frames.
"""

from __future__ import annotations

import threading

from protocol import (
    Ack,
    Decoder,
    Encoder,
    Heartbeat,
    ModeAction,
    ModeCommand,
    Setpoint,
    SetpointMode,
    Telemetry,
)
from simulator import Board, InProcessLink

BOARD_SECONDS = 60.0
RATE_HZ = 5000
HEARTBEAT_SAMPLES = RATE_HZ // 10  # every 100 ms of board time
SETPOINT_SAMPLES = RATE_HZ // 50  # every 20 ms


def test_sixty_board_seconds_with_a_command_writer_lose_no_frame() -> None:
    board = Board("static", seed=3, batch=32)  # fewer frames to encode; the race is the same
    chunk = 250  # samples per read
    link = InProcessLink(board, realtime=False, chunk_samples=chunk)
    stop = threading.Event()
    turn = threading.Condition()
    due = [0]  # board sample at which the writer writes next; the reader stays within a read
    sent: list[int] = []
    encoder = Encoder()

    def write(msg: object) -> None:
        link.write(encoder.encode(msg))  # type: ignore[arg-type]
        assert encoder.last_seq is not None
        sent.append(encoder.last_seq)

    def writer() -> None:
        write(ModeCommand(ModeAction.ARM))
        next_heartbeat = next_setpoint = 0
        counter = 0
        while not stop.is_set():
            with turn:
                turn.wait_for(lambda: stop.is_set() or board.samples >= due[0], timeout=5.0)
            now = board.samples
            while next_heartbeat <= now:  # what fell due during the last read, at its rate
                write(Heartbeat(counter))
                counter += 1
                next_heartbeat += HEARTBEAT_SAMPLES
            while next_setpoint <= now:
                write(Setpoint(SetpointMode.NEUTRAL, ttl_ms=250))
                next_setpoint += SETPOINT_SAMPLES
            with turn:
                due[0] = min(next_heartbeat, next_setpoint)
                turn.notify_all()

    decoder = Decoder(receiver="host")
    acked: list[int] = []
    samples = 0
    thread = threading.Thread(target=writer, name="test-commands", daemon=True)
    with link:
        thread.start()
        try:
            while board.samples < BOARD_SECONDS * RATE_HZ:
                with turn:  # the writer's next command falls inside this read or the next
                    turn.wait_for(lambda: board.samples < due[0] + chunk, timeout=5.0)
                data = link.read(65536, 0.0)  # steps the board while the writer writes
                with turn:
                    turn.notify_all()
                for msg in decoder.feed(data):
                    if isinstance(msg, Telemetry):
                        samples += len(msg.samples)
                    elif isinstance(msg, Ack):
                        acked.append(msg.command_seq)
        finally:
            stop.set()
            with turn:
                turn.notify_all()
            thread.join(timeout=5.0)
        for msg in decoder.feed(link.read(65536, 0.0)) + decoder.flush():
            if isinstance(msg, Ack):
                acked.append(msg.command_seq)
    s = decoder.stats
    assert len(sent) > 0.95 * BOARD_SECONDS * (10 + 50)  # the writer kept up
    assert acked == sent  # every command answered once, in order
    assert samples >= BOARD_SECONDS * RATE_HZ - 32
    assert (s.frames_lost, s.frames_reordered, s.frames_duplicate) == (0, 0, 0)
    assert (s.crc_errors, s.bytes_skipped, s.seq_resyncs, s.sender_restarts) == (0, 0, 0, 0)
