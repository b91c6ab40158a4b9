"""What the live page, Foxglove and MCAP cost the gateway: imu latency with them off and on.

Two runs of the same set-up as ``stabplat bench gateway`` (the simulated board on a pty, the
gateway reading it, a Zenoh subscriber timing ``stabplat/bench/imu``), one after the other:
first plain, then with ``--record-mcap`` and ``--foxglove`` on, a client streaming ``GET /live``
(the page's stream) and a Foxglove WebSocket client subscribed to ``/attitude``. Latency as in
bench_gateway (the newest sample's host time to the subscriber's callback). Printed:

    viz.latency p99_ms_off=N p99_ms_on=M delta_ms=D
    viz.latency p50_ms_off=N p50_ms_on=M
    viz.cpu percent_off=N percent_on=M
    viz.clients live_events=N foxglove_messages=N mcap_bytes=N

The target: ``delta_ms`` (p99 on minus off) within 1 ms. ``--duration S`` (default 30) per run.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _bench_gateway() -> Any:
    spec = importlib.util.spec_from_file_location("bench_gateway", Path(__file__).with_name(
        "bench_gateway.py"))  # fmt: skip
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_bg = _bench_gateway()


class _Clients:
    """The page's stream and a Foxglove subscriber, on threads of their own."""

    def __init__(self, http_port: int, fox_port: int) -> None:
        self.live_events = 0
        self.fox_messages = 0
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._live, args=(http_port,), daemon=True),
            threading.Thread(target=lambda: asyncio.run(self._fox(fox_port)), daemon=True),
        ]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)

    def _live(self, port: int) -> None:
        import httpx

        while not self._stop.is_set():
            try:
                with httpx.stream("GET", f"http://127.0.0.1:{port}/live", timeout=10) as r:
                    for line in r.iter_lines():
                        if line.startswith("event: "):
                            self.live_events += 1
                        if self._stop.is_set():
                            return
            except httpx.HTTPError:
                time.sleep(0.5)

    async def _fox(self, port: int) -> None:
        import websockets

        while not self._stop.is_set():
            try:
                async with websockets.connect(
                    f"ws://127.0.0.1:{port}",
                    subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                ) as ws:
                    while not self._stop.is_set():
                        msg = await asyncio.wait_for(ws.recv(), 5)
                        if isinstance(msg, str):
                            data = json.loads(msg)
                            if data.get("op") == "advertise":
                                ids = [
                                    c["id"] for c in data["channels"] if c["topic"] == "/attitude"
                                ]
                                if ids:
                                    sub = [{"id": 1, "channelId": ids[0]}]
                                    await ws.send(
                                        json.dumps({"op": "subscribe", "subscriptions": sub})
                                    )
                        elif msg[0] == 0x01 and struct.unpack_from("<I", msg, 1)[0] == 1:
                            self.fox_messages += 1
            except (OSError, TimeoutError, Exception):  # not up yet, or closing
                await asyncio.sleep(0.5)


def _run(args: argparse.Namespace, viz: bool) -> dict[str, Any]:
    import zenoh

    from gateway.imu_codec import decode_imu

    http_port, zenoh_port, fox_port = _bg._free_port(), _bg._free_port(), _bg._free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    latencies: list[float] = []
    recording = threading.Event()
    lock = threading.Lock()

    def on_imu(sample: zenoh.Sample) -> None:
        received = time.time()
        if recording.is_set():
            batch = decode_imu(sample.payload.to_bytes())
            with lock:
                latencies.append(received - float(batch.t_host[-1]))

    sim = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "sim", "--pty", "--scenario", args.scenario,
         "--seed", "1", "--rate", "5000", "--batch", "10"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert sim.stdout is not None
    pty_path = sim.stdout.readline().strip()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "bench.toml").touch()  # an explicit --config must exist
        mcap = Path(tmp) / "bench.mcap"
        cmd = [
            sys.executable, "-m", "gateway.cli", "run", "--port", pty_path,
            "--device", "bench", "--http", f"127.0.0.1:{http_port}",
            "--zenoh-listen", endpoint, "--config", str(Path(tmp) / "bench.toml"),
            "--log-level", "WARNING",
        ]  # fmt: skip
        if viz:
            cmd += ["--record-mcap", str(mcap), "--foxglove", f"127.0.0.1:{fox_port}"]
        gateway = subprocess.Popen(cmd, cwd=ROOT)
        clients = _Clients(http_port, fox_port) if viz else None
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("scouting/multicast/enabled", "false")
        try:
            with (
                zenoh.open(config) as session,
                session.declare_subscriber("stabplat/bench/imu", on_imu),
            ):
                if clients is not None:
                    clients.start()
                time.sleep(args.warmup)
                cpu0, wall0 = _bg._proc_cpu_s(gateway.pid), time.monotonic()
                recording.set()
                time.sleep(args.duration)
                recording.clear()
                out["cpu"] = (
                    100 * (_bg._proc_cpu_s(gateway.pid) - cpu0) / (time.monotonic() - wall0)
                )
                if clients is not None:
                    clients.stop()
                    out["live_events"], out["fox"] = clients.live_events, clients.fox_messages
        finally:
            for proc in (gateway, sim):
                proc.send_signal(signal.SIGINT if proc is sim else signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
        out["mcap_bytes"] = mcap.stat().st_size if mcap.exists() else 0
    lat = np.asarray(latencies) * 1e3
    out["p50"], out["p99"] = (np.percentile(lat, q) if lat.size else float("nan") for q in (50, 99))
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="stabplat bench viz", description=__doc__)
    parser.add_argument("--duration", type=float, default=30.0, help="measured seconds per run")
    parser.add_argument("--warmup", type=float, default=8.0, help="seconds excluded at start")
    parser.add_argument("--scenario", default="ship", help="simulator scenario")
    args = parser.parse_args(argv)
    off = _run(args, viz=False)
    on = _run(args, viz=True)
    print(
        f"viz.latency p99_ms_off={off['p99']:.3f} p99_ms_on={on['p99']:.3f} "
        f"delta_ms={on['p99'] - off['p99']:.3f}"
    )
    print(f"viz.latency p50_ms_off={off['p50']:.3f} p50_ms_on={on['p50']:.3f}")
    print(f"viz.cpu percent_off={off['cpu']:.1f} percent_on={on['cpu']:.1f}")
    print(
        f"viz.clients live_events={on.get('live_events', 0)} "
        f"foxglove_messages={on.get('fox', 0)} mcap_bytes={on['mcap_bytes']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
