"""REST under load: 20 concurrent clients read ``GET /state`` while the gateway streams at 5 kHz.

Three processes, as in `stabplat bench gateway`: the simulated board on a real pty (``stabplat
sim --pty``), the gateway reading it (``stabplat run --port <pty>``, estimator on), and this
one, which runs ``--clients`` asyncio clients (one HTTP/1.1 keep-alive connection each, each
sending its next request as soon as the last one answered: status 200 and the whole JSON body
read) and a client-mode Zenoh session counting ``stabplat/bench/attitude`` messages. The
clients speak HTTP over asyncio streams rather than through httpx: on a 2-core machine the
load generator shares the cores with the gateway, and httpx spends several times the CPU of
the gateway's answer per request, so it measured mostly itself (``--httpx`` runs it that way
still, for comparison). The clients run in a process of their own, and so does the
gateway: the subscriber here shares its interpreter with neither. Printed, over the measured
``--duration`` (default 30 s):

    rest.state req_per_s=N p50_ms=N p99_ms=N errors=N attitude_hz=N attitude_min_hz=N

``attitude_hz`` is the mean rate of attitude messages; ``attitude_min_hz`` the lowest rate in
any whole second of the run. A second line, ``rest.gateway attitude_put_hz=N
samples_per_s=N cpu_percent=N client_cpu_percent=N load=N``, is the gateway's own count of
attitude puts and samples read over the same window (from ``/stats``), to tell a gateway that
falls behind from messages lost on the way, the CPU of the gateway and of the clients (% of one
core) and the machine's load average.
Goal: >= 200 req/s, p99 < 50 ms, 0 errors, attitude >= 99 Hz
throughout (the default publish rate is 100 Hz).
"""

from __future__ import annotations

import argparse
import asyncio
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

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _load_httpx(base: str, clients: int, duration: float) -> tuple[list[float], int]:
    """The same load through httpx (``--httpx``): several times the client CPU per request,
    so on a small machine it measures the client as much as the gateway."""
    import httpx

    latencies: list[float] = []
    errors = 0
    stop_at = time.monotonic() + duration

    async def one() -> None:
        nonlocal errors
        async with httpx.AsyncClient(base_url=base, timeout=10.0) as client:
            while time.monotonic() < stop_at:
                started = time.perf_counter()
                try:
                    response = await client.get("/state")
                    ok = response.status_code == 200
                except httpx.HTTPError:
                    ok = False
                if ok:
                    latencies.append(time.perf_counter() - started)
                else:
                    errors += 1

    await asyncio.gather(*(one() for _ in range(clients)))
    return latencies, errors


_REQUEST = (
    b"GET /state HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: */*\r\nUser-Agent: stabplat-bench\r\n\r\n"
)


async def _load(host: str, port: int, clients: int, duration: float) -> tuple[list[float], int]:
    """``clients`` HTTP/1.1 keep-alive connections, each sending its next ``GET /state`` as
    soon as the last answer is read whole. An answer counts when its status is 200 and its
    body, read to its Content-Length, is a JSON object; anything else (another status, a
    closed or stalled connection: 10 s) is an error, and the connection is made anew."""
    latencies: list[float] = []
    errors = 0
    stop_at = time.monotonic() + duration

    async def get(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> bool:
        writer.write(_REQUEST)
        head = await reader.readuntil(b"\r\n\r\n")
        status_line, *lines = head.decode("latin-1").split("\r\n")
        length = 0
        for line in lines:
            name, _, value = line.partition(":")
            if name.lower() == "content-length":
                length = int(value)
        body = await reader.readexactly(length)
        return status_line.split(" ", 2)[1] == "200" and body[:1] == b"{" and body[-1:] == b"}"

    async def one() -> None:
        nonlocal errors
        connection: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        while time.monotonic() < stop_at:
            started = time.perf_counter()
            try:
                if connection is None:
                    connection = await asyncio.open_connection(host, port)
                ok = await asyncio.wait_for(get(*connection), 10.0)
            except (TimeoutError, OSError, asyncio.IncompleteReadError, ValueError):
                ok = False
                if connection is not None:
                    connection[1].close()
                connection = None
            if ok:
                latencies.append(time.perf_counter() - started)
            else:
                errors += 1
        if connection is not None:
            connection[1].close()

    await asyncio.gather(*(one() for _ in range(clients)))
    return latencies, errors


def _load_child(argv: list[str]) -> int:
    """``--load HOST PORT CLIENTS SECONDS [httpx]``: the load in a process of its own; says
    ``started`` when it begins, then prints the latencies and the error count as JSON."""
    host, port, clients, duration = argv[0], int(argv[1]), int(argv[2]), float(argv[3])
    print("started", flush=True)
    if argv[4:] == ["httpx"]:
        load = _load_httpx(f"http://{host}:{port}", clients, duration)
    else:
        load = _load(host, port, clients, duration)
    latencies, errors = asyncio.run(load)
    print(json.dumps({"latencies": latencies, "errors": errors}), flush=True)
    return 0


def _gateway_counts(base: str) -> tuple[float, int, int]:
    """(uptime s, attitude messages put, samples read) by the gateway's own counters."""
    import httpx

    stats = httpx.get(f"{base}/stats", timeout=10).json()
    attitude = stats["publishers"]["zenoh/attitude"]["published"]
    return float(stats["uptime_s"]), int(attitude), int(stats["pipeline"]["samples"])


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_ready(base: str, timeout: float) -> bool:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/state", timeout=2).json().get("attitude") is not None:
                return True
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.2)
    return False


def main(argv: list[str]) -> int:
    if argv[:1] == ["--load"]:
        return _load_child(argv[1:])
    parser = argparse.ArgumentParser(prog="stabplat bench rest", description=__doc__)
    parser.add_argument("--duration", type=float, default=30.0, help="measured seconds")
    parser.add_argument("--clients", type=int, default=20, help="concurrent REST clients")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds before measuring")
    parser.add_argument(
        "--httpx", action="store_true", help="load through httpx clients (the old, heavier client)"
    )
    args = parser.parse_args(argv)

    import zenoh

    http_port, zenoh_port = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    base = f"http://127.0.0.1:{http_port}"
    arrivals: list[float] = []
    lock = threading.Lock()
    recording = threading.Event()

    def on_attitude(sample: zenoh.Sample) -> None:
        if recording.is_set():
            with lock:
                arrivals.append(time.monotonic())

    sim = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "sim", "--pty", "--scenario", "ship",
         "--seed", "1", "--rate", "5000", "--batch", "10"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert sim.stdout is not None
    pty_path = sim.stdout.readline().strip()
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "bench.toml").touch()  # an explicit --config must exist
        gateway = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "run", "--port", pty_path,
             "--device", "bench", "--http", f"127.0.0.1:{http_port}",
             "--zenoh-listen", endpoint, "--config", str(Path(tmp) / "bench.toml"),
             "--log-level", "WARNING"],
            cwd=ROOT,
        )  # fmt: skip
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("scouting/multicast/enabled", "false")
        try:
            if not _wait_ready(base, 300):
                print("rest.error the gateway never served an attitude", file=sys.stderr)
                return 1
            with (
                zenoh.open(config) as session,
                session.declare_subscriber("stabplat/bench/attitude", on_attitude),
            ):
                time.sleep(args.warmup)
                # The clients run in a process of their own: sharing this one's interpreter
                # with the subscriber, they would hold up its callbacks (and Zenoh, seeing a
                # slow subscriber, drops: the gateway's puts use DROP congestion control).
                client = subprocess.Popen(
                    [sys.executable, str(Path(__file__).resolve()), "--load", "127.0.0.1",
                     str(http_port), str(args.clients), str(args.duration),
                     *(["httpx"] if args.httpx else [])],
                    cwd=ROOT, stdout=subprocess.PIPE, text=True,
                )  # fmt: skip
                assert client.stdout is not None
                client.stdout.readline()  # "started"
                recording.set()
                started = time.monotonic()
                before = _gateway_counts(base)
                cpu_before = (_cpu_s(gateway.pid), _cpu_s(client.pid))
                result = json.loads(client.stdout.readline() or "{}")
                span = time.monotonic() - started
                recording.clear()
                cpu = (_cpu_s(gateway.pid) - cpu_before[0], _cpu_s(client.pid) - cpu_before[1])
                client.wait(timeout=30)
                latencies, errors = result.get("latencies", []), result.get("errors", -1)
                after = _gateway_counts(base)
        finally:
            for proc in (gateway, sim):
                proc.send_signal(signal.SIGINT if proc is sim else signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
    if not latencies:
        print("rest.error no request answered", file=sys.stderr)
        return 1
    ms = np.asarray(latencies) * 1e3
    with lock:
        t = np.asarray(arrivals) - started
    whole = int(span)
    per_second = np.bincount(t[(t >= 0) & (t < whole)].astype(int), minlength=whole)
    print(
        f"rest.state req_per_s={len(ms) / span:.0f} p50_ms={np.percentile(ms, 50):.1f} "
        f"p99_ms={np.percentile(ms, 99):.1f} errors={errors} "
        f"attitude_hz={len(t) / span:.1f} attitude_min_hz={per_second.min() if whole else 0}"
    )
    window = after[0] - before[0]
    print(
        f"rest.gateway attitude_put_hz={(after[1] - before[1]) / window:.1f} "
        f"samples_per_s={(after[2] - before[2]) / window:.0f} "
        f"cpu_percent={100 * cpu[0] / span:.1f} client_cpu_percent={100 * cpu[1] / span:.1f} "
        f"load={os.getloadavg()[0]:.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
