"""The board behind real transports: in-process, a real pty opened by pyserial, TCP socket://."""

from __future__ import annotations

import time

import pytest
import serial

from protocol import Ack, Decoder, Encoder, Heartbeat, ModeAction, ModeCommand, Status, Telemetry
from simulator import Board, InProcessLink, LinkClosedError, PtyServer, TcpServer


def _collect(read: object, want: type, seconds: float = 3.0) -> list[object]:
    dec = Decoder()
    got: list[object] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        got += dec.feed(read())  # type: ignore[operator]
        if any(isinstance(m, want) for m in got):
            break
    return got


def test_inprocess_on_demand_and_realtime() -> None:
    with InProcessLink(Board("static", seed=1), realtime=False) as link:
        msgs = Decoder().feed(link.read(100_000, 0.0))
        assert any(isinstance(m, Telemetry) for m in msgs)
        enc = Encoder()
        link.write(enc.encode(ModeCommand(ModeAction.ARM)))
        acks = [m for m in Decoder().feed(link.read(100_000, 0.0)) if isinstance(m, Ack)]
        assert acks and acks[0].ok and acks[0].command_seq == 0
    try:
        link.read(10, 0.0)
    except LinkClosedError:
        pass
    else:
        raise AssertionError("read after close must raise")
    board = Board("static", seed=1)
    with InProcessLink(board, realtime=True) as link:
        time.sleep(0.3)
        msgs = Decoder().feed(link.read(1 << 20, 0.5))
        n = sum(len(m) for m in msgs if isinstance(m, Telemetry))
        assert 500 < n < 3000  # about 0.3 s of 5 kHz samples: paced, not free-running


def test_pty_is_a_serial_port_that_survives_reopening() -> None:
    with PtyServer(Board("static", seed=2)) as server:
        for _ in range(2):  # open, close, open again
            with serial.Serial(server.path, baudrate=2_000_000, timeout=0.2) as port:
                port.write(Encoder().encode(Heartbeat(5)))
                msgs = _collect(lambda p=port: p.read(4096), Ack)
                assert any(isinstance(m, Telemetry) for m in msgs)
                assert any(isinstance(m, Ack) and m.ok for m in msgs)
        url = serial.serial_for_url(server.path, timeout=0.2)
        try:
            assert _collect(lambda: url.read(4096), Status)
        finally:
            url.close()


def test_tcp_reached_by_pyserial_socket_url() -> None:
    with TcpServer(Board("ship", seed=3), host="127.0.0.1", port=0) as server:
        for _ in range(2):
            port = serial.serial_for_url(f"socket://127.0.0.1:{server.port}", timeout=0.2)
            try:
                port.write(Encoder().encode(ModeCommand(ModeAction.ARM)))
                msgs = _collect(lambda p=port: p.read(4096), Ack)
                acks = [m for m in msgs if isinstance(m, Ack)]
                assert acks and acks[0].ok
                assert any(isinstance(m, Telemetry) for m in msgs)
            finally:
                port.close()


@pytest.mark.parametrize(
    ("stop", "inherited_ignore"),
    [("SIGINT", False), ("SIGINT", True), ("SIGTERM", False)],
)
def test_cli_serves_a_pty_until_interrupted(stop: str, inherited_ignore: bool) -> None:
    """`stabplat sim --pty` prints a path that pyserial opens; Ctrl-C or SIGTERM ends it
    cleanly, also when the process started with SIGINT ignored (inherited from its parent,
    as it can be under a test runner or a shell's background job)."""
    import signal
    import subprocess
    import sys

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    proc = subprocess.Popen(
        [sys.executable, "-c", "from gateway.cli import main; raise SystemExit(main())",
         "sim", "--pty", "--scenario", "ship"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        preexec_fn=ignore_sigint if inherited_ignore else None,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        with serial.Serial(path, timeout=0.2) as port:
            assert _collect(lambda: port.read(4096), Telemetry, seconds=10.0)
        proc.send_signal(getattr(signal, stop))
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_pacing_wakes_when_each_frame_is_full(monkeypatch: pytest.MonkeyPatch) -> None:
    """The pacing logic on a fake clock (what the load of a shared machine cannot disturb): a
    loop that sleeps until `next_wake()` gets exactly one telemetry frame per tick, one frame
    period (2 ms at 5 kHz with batches of 10) after the last, its last sample just taken."""
    from simulator import transports

    now = [100.0]
    monkeypatch.setattr(transports.time, "monotonic", lambda: now[0])
    board = Board("static", seed=2)
    paced = transports._Paced(board)  # noqa: SLF001
    dec = Decoder()
    dec.feed(paced.tick())  # t0: nothing due yet, maybe the start-up status
    wakes: list[float] = []
    for _ in range(200):
        now[0] = paced.next_wake()
        wakes.append(now[0])
        frames = [m for m in dec.feed(paced.tick()) if isinstance(m, Telemetry)]
        assert len(frames) == 1, (len(wakes), frames)
        assert len(frames[0].samples) == board.batch
    period = board.batch / board.rate_hz
    gaps = [b - a for a, b in zip(wakes, wakes[1:], strict=False)]
    assert max(abs(g - period) for g in gaps) < 1e-9, (min(gaps), max(gaps))


def test_pty_board_sends_each_frame_when_it_is_full() -> None:
    """Paced like the real UART, on a real pty: at 5 kHz with batches of 10 a frame leaves every
    2 ms, so a reader that keeps up sees about one frame per read (not five frames bunched every
    10 ms). Wall-clock behaviour, so the best of three one-second windows is judged: a burst
    of load from another process stalls one window, not the server's schedule (the schedule
    itself is tested on a fake clock above)."""
    with (
        PtyServer(Board("static", seed=2)) as server,
        serial.Serial(server.path, timeout=0.1) as port,
    ):
        dec = Decoder()
        medians: list[int] = []
        for _ in range(3):
            frames_per_read: list[int] = []
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                first = port.read(1)
                data = first + port.read(port.in_waiting)
                frames_per_read.append(sum(isinstance(m, Telemetry) for m in dec.feed(data)))
            busy = sorted(n for n in frames_per_read if n)
            assert len(busy) > 50, busy  # ~500 frames in the second, in many reads
            medians.append(busy[len(busy) // 2])
            if medians[-1] == 1:
                break
        assert min(medians) == 1, medians  # the median read holds one frame


def test_a_stalled_process_catches_up_without_reading_as_the_hosts_silence() -> None:
    # the board and the host stall together (one process, or a starved machine): after the
    # stall the board bursts at most 0.4 of its heartbeat timeout and skips the rest, so a
    # host that was heartbeating does not see HEARTBEAT_LOST latched for its own stall
    from protocol import Fault
    from simulator.transports import _Paced

    board = Board("static", seed=1)
    paced = _Paced(board)
    enc = Encoder()
    paced.receive(enc.encode(ModeCommand(ModeAction.ARM)))
    for _ in range(5):  # heartbeats every 0.1 s of board time
        paced.receive(enc.encode(Heartbeat(0)))
        paced.step(round(0.1 * board.rate_hz))
    paced.receive(enc.encode(Heartbeat(0)))
    samples = board.samples
    paced._t0 -= 2.0  # two seconds of wall time with nothing run: the stall
    paced.tick()
    burst_s = (board.samples - samples) / board.rate_hz
    assert 0.1 < burst_s <= 0.4 * board.heartbeat_timeout_ms / 1000.0 + 1e-9, burst_s
    assert Fault.HEARTBEAT_LOST not in board.faults
    # a host that really went silent still trips it, in board time
    paced.step(round(0.6 * board.rate_hz))
    assert Fault.HEARTBEAT_LOST in board.faults
