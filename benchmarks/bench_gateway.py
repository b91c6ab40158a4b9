"""Gateway benchmark: latency, CPU and memory of `stabplat run` at 5 kHz.

Three processes, as in the field: the simulated board live on a real pty (``stabplat sim
--pty``), the gateway reading it (``stabplat run --port <pty>``, estimator on), and this one,
a client-mode Zenoh session subscribed to ``stabplat/bench/imu``. The gateway's CPU and memory
are its own, read from /proc.

Latency: for each imu message, the receipt time (host clock, in the subscriber's callback)
minus the host time of its newest sample, which the gateway derives from the board tick with
its published offset and drift map. That map is a lower envelope of arrival delays, so the
figure is the time from the sample reaching the host (serial read) to a subscriber holding it:
decoding, calibration, estimation, publishing, Zenoh on loopback. Printed (medians of the run):

    gateway.latency p50_ms=N p99_ms=N
    gateway.latency_in_gateway p50_ms=N p99_ms=N   (serial read -> subscriber: the gateway's share)
    gateway.cpu percent=N relay_percent=M ratio=R
                                     (of one core, after warm-up: the gateway, and a minimal
                                     relay measured in the same run, see below)
    gateway.memory rss_mb_start=N rss_mb_end=N
    gateway.throughput samples_per_s=N imu_messages=N dropped=N
    gateway.relay samples_per_s=N imu_messages=N   (what the relay's subscriber received)

The reference for the CPU figure is a minimal relay, run beside the gateway in the same
window on a second simulated board: it reads its pty, decodes the frames and puts each
frame's samples on Zenoh, nothing else (``--relay PTY ENDPOINT`` runs it). It does that part
of the gateway's job the way the gateway does: the same decoder
(``gateway._kernels.host_decoder()``), reading whatever the port holds as soon as it holds
anything (each frame leaves when it arrives, not 20 ms of frames at a time), and a
subscriber in this process receives its puts, as one receives the gateway's ``imu``.
Absolute CPU figures do not travel between machines; the ratio does (goal: <= 2).

``--duration S`` (default 600) sets the measured time; ``--warmup S`` (default 5) is excluded.

``--reader [S]`` (default 10) measures instead the gateway's reader thread in this process
(:func:`reader`): ``gateway.reader thread_percent=N process_percent=N reads_per_s=N``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def _proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def relay(pty_path: str, endpoint: str) -> int:
    """The minimal relay: pty -> decoder -> each telemetry frame's samples on Zenoh.

    It reads as the gateway does, whatever the port holds as soon as it holds anything (one
    ``select`` and one ``os.read``), so each frame goes out when it arrives: pyserial's
    ``read(65536)`` with a timeout would wait out the timeout and hand over 20 ms of frames
    at a time, a relay with ten times fewer wake-ups and ten times the latency. It decodes
    with the gateway's own decoder (``host_decoder()``: the protocol decoder with the
    compiled run check and unpacker), so that part costs both the same."""
    import select

    import serial
    import zenoh

    from gateway._kernels import host_decoder
    from protocol.messages import Telemetry

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    decoder = host_decoder()  # the gateway's decoding, done the same way
    with (
        serial.Serial(pty_path, 2_000_000, timeout=0.02) as port,
        zenoh.open(config) as session,
    ):
        publisher = session.declare_publisher(
            "stabplat/relay/imu", congestion_control=zenoh.CongestionControl.DROP
        )
        fd = port.fileno()
        while not stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.02)
            if not ready:
                continue
            data = os.read(fd, 65536)
            for msg in decoder.feed(data):
                if isinstance(msg, Telemetry):
                    publisher.put(msg.samples.tobytes())
        publisher.undeclare()
    return 0


def reader(seconds: float) -> int:
    """The gateway's reader thread alone, in this process: the real Gateway and Zenoh bridge
    fed the simulator's bytes one 2 ms frame per read, as the pty brings them, with a
    subscriber on ``imu``; prints the reader thread's CPU and the process's (of one core,
    after 3 s of warm-up). No pty and no second process: the figure to compare two versions
    of the reader path with, interleaved, on a busy machine.

        gateway.reader thread_percent=N process_percent=N reads_per_s=N
    """
    import tempfile

    import zenoh

    from gateway.runtime import build_gateway
    from gateway.settings import load_settings
    from simulator import Board, InProcessLink

    board = InProcessLink(Board(scenario="ship", seed=1, rate_hz=5000, batch=10), realtime=False,
                          chunk_samples=10)  # fmt: skip
    reads: list[bytes] = []
    while len(reads) < int((seconds + 4.0) * 500):  # one frame (10 samples) a read
        data = board.read(65536, 0.0)
        if data:
            reads.append(bytes(data))
    paced = _PacedReads(reads, period_s=0.002)
    zenoh_port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        settings = load_settings({
            "config_file": str(Path(tmp) / "bench.toml"), "device": "bench",
            "http": {"host": "127.0.0.1", "port": _free_port()},
            "zenoh": {"listen": [f"tcp/127.0.0.1:{zenoh_port}"]},
        })  # fmt: skip
        gateway = build_gateway(settings, source=(lambda: paced, "paced", None))
        with (
            gateway,
            zenoh.open(_client_config(f"tcp/127.0.0.1:{zenoh_port}")) as session,
            session.declare_subscriber("stabplat/bench/imu", lambda _: None),
        ):
            time.sleep(3.0)
            tid = _thread_id("stabplat-reader")
            thread0, cpu0, wall0 = _thread_cpu_s(tid), time.process_time(), time.monotonic()
            reads0 = gateway.pipeline.counters.reads
            time.sleep(seconds)
            span = time.monotonic() - wall0
            thread_pct = 100.0 * (_thread_cpu_s(tid) - thread0) / span
            process_pct = 100.0 * (time.process_time() - cpu0) / span
            reads_per_s = (gateway.pipeline.counters.reads - reads0) / span
    print(
        f"gateway.reader thread_percent={thread_pct:.1f} process_percent={process_pct:.1f} "
        f"reads_per_s={reads_per_s:.0f}"
    )
    return 0


class _PacedReads:
    """A transport handing out ``reads`` one per ``period_s``, as a pty brings the frames."""

    def __init__(self, reads: list[bytes], period_s: float) -> None:
        self._reads = reads
        self._period_s = period_s
        self._next = 0
        self._start: float | None = None

    def read(self, max_bytes: int, timeout: float) -> bytes:
        if self._start is None:
            self._start = time.monotonic()
        if self._next >= len(self._reads):
            time.sleep(timeout)
            return b""
        wait = self._start + self._next * self._period_s - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, timeout))
            if wait > timeout:
                return b""
        self._next += 1
        return self._reads[self._next - 1]

    def write(self, data: bytes) -> None:
        """The board's answers are not simulated: commands go nowhere."""

    def close(self) -> None:
        """Nothing to close."""


def _thread_id(name: str) -> int:
    for thread in threading.enumerate():
        if thread.name == name and thread.native_id is not None:
            return thread.native_id
    raise RuntimeError(f"no thread named {name}")


def _thread_cpu_s(tid: int) -> float:
    fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str]) -> int:
    if argv[:1] == ["--relay"]:
        return relay(argv[1], argv[2])
    if argv[:1] == ["--reader"]:
        return reader(float(argv[1]) if len(argv) > 1 else 10.0)
    parser = argparse.ArgumentParser(prog="stabplat bench gateway", description=__doc__)
    parser.add_argument("--duration", type=float, default=600.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds excluded at start")
    parser.add_argument("--scenario", default="ship", help="simulator scenario")
    args = parser.parse_args(argv)

    import zenoh

    from gateway.imu_codec import decode_imu
    from protocol.messages import SAMPLE_DTYPE

    http_port, zenoh_port = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    latencies: list[float] = []
    host_latencies: list[float] = []
    samples = [0]
    recording = threading.Event()
    lock = threading.Lock()

    def on_imu(sample: zenoh.Sample) -> None:
        received = time.time()
        if not recording.is_set():
            return
        batch = decode_imu(sample.payload.to_bytes())
        newest = float(batch.t_host[-1])
        with lock:
            latencies.append(received - newest)
            host_latencies.append(received - batch.t_read_host)
            samples[0] += len(batch.t_board_s)

    relayed = [0, 0]  # messages, bytes

    def on_relay(sample: zenoh.Sample) -> None:
        if recording.is_set():
            with lock:
                relayed[0] += 1
                relayed[1] += len(sample.payload)

    def board() -> tuple[subprocess.Popen[str], str]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "sim", "--pty", "--scenario", args.scenario,
             "--seed", "1", "--rate", "5000", "--batch", "10"],
            cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stdout is not None
        return proc, proc.stdout.readline().strip()

    sim, pty_path = board()
    relay_sim, relay_pty = board()
    relay_endpoint = f"tcp/127.0.0.1:{_free_port()}"
    relay_proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--relay", relay_pty, relay_endpoint],
        cwd=ROOT,
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "bench.toml").touch()  # an explicit --config must exist
        cmd = [
            sys.executable, "-m", "gateway.cli", "run", "--port", pty_path,
            "--device", "bench", "--http", f"127.0.0.1:{http_port}",
            "--zenoh-listen", endpoint, "--config", str(Path(tmp) / "bench.toml"),
            "--log-level", "WARNING",
        ]  # fmt: skip
        gateway = subprocess.Popen(cmd, cwd=ROOT)
        try:
            with (
                zenoh.open(_client_config(endpoint)) as session,
                session.declare_subscriber("stabplat/bench/imu", on_imu),
                # the relay's samples reach a subscriber too: the same network work
                zenoh.open(_client_config(relay_endpoint)) as relay_session,
                relay_session.declare_subscriber("stabplat/relay/imu", on_relay),
            ):
                _wait_attitude(http_port, 300.0)  # the gateway starts in the background
                time.sleep(args.warmup)
                if gateway.poll() is not None:
                    print("gateway.error exited during warm-up", file=sys.stderr)
                    return 1
                cpu0, wall0 = _proc_cpu_s(gateway.pid), time.monotonic()
                relay0 = _proc_cpu_s(relay_proc.pid)
                rss_start = _proc_rss_mb(gateway.pid)
                recording.set()
                time.sleep(args.duration)
                recording.clear()
                cpu1, wall1 = _proc_cpu_s(gateway.pid), time.monotonic()
                relay1 = _proc_cpu_s(relay_proc.pid)
                rss_end = _proc_rss_mb(gateway.pid)
                stats = _stats(http_port)
        finally:
            for proc in (gateway, relay_proc, sim, relay_sim):
                proc.send_signal(signal.SIGINT if proc in (sim, relay_sim) else signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()

    with lock:
        lat_ms = np.asarray(latencies) * 1e3
        host_ms = np.asarray(host_latencies) * 1e3
        n_samples = samples[0]
        relay_messages, relay_bytes = relayed
    if lat_ms.size == 0:
        print("gateway.error no imu messages received", file=sys.stderr)
        return 1
    span = wall1 - wall0
    dropped = stats.get("publishers", {}).get("zenoh/queue", {}).get("dropped", -1)
    print(
        f"gateway.latency p50_ms={np.percentile(lat_ms, 50):.3f} "
        f"p99_ms={np.percentile(lat_ms, 99):.3f}"
    )
    print(
        f"gateway.latency_in_gateway p50_ms={np.percentile(host_ms, 50):.3f} "
        f"p99_ms={np.percentile(host_ms, 99):.3f}"
    )
    gateway_pct = 100.0 * (cpu1 - cpu0) / span
    relay_pct = 100.0 * (relay1 - relay0) / span
    ratio = gateway_pct / relay_pct if relay_pct > 0 else float("inf")
    print(
        f"gateway.cpu percent={gateway_pct:.1f} relay_percent={relay_pct:.1f} ratio={ratio:.2f}"
    )
    print(f"gateway.memory rss_mb_start={rss_start:.1f} rss_mb_end={rss_end:.1f}")
    print(
        f"gateway.throughput samples_per_s={n_samples / span:.0f} "
        f"imu_messages={lat_ms.size} dropped={dropped}"
    )
    print(
        f"gateway.relay samples_per_s={relay_bytes / SAMPLE_DTYPE.itemsize / span:.0f} "
        f"imu_messages={relay_messages}"
    )
    return 0


def _client_config(endpoint: str) -> Any:
    """A client-mode Zenoh config reaching ``endpoint`` only (waits for it)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/timeout_ms", "-1")
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def _wait_attitude(port: int, timeout_s: float) -> None:
    """Until ``GET /state`` holds an attitude (REST answers before the gateway runs)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = _get_json(port, "/state")
        if state.get("attitude") is not None:
            return
        time.sleep(0.2)


def _get_json(port: int, path: str) -> dict[str, Any]:
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5) as resp:
            return dict(json.loads(resp.read()))
    except (OSError, ValueError):
        return {}


def _stats(port: int) -> dict[str, Any]:
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/stats", timeout=5) as resp:
            return dict(json.loads(resp.read()))
    except OSError:
        return {}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
