"""What the live page, Foxglove and MCAP cost the gateway: imu latency with them off and on.

The set-up of ``stabplat bench gateway`` (a simulated board on a pty, the gateway reading it,
a Zenoh subscriber timing ``stabplat/bench/imu``), twice at once, on two boards: one gateway
plain, one with ``--record-mcap`` and ``--foxglove`` on, a client streaming ``GET /live`` (the
page's stream) and a Foxglove WebSocket client subscribed to ``/attitude``. Both are timed
over the same seconds, so the load other programs put on the machine falls on both alike
(run one after the other, two runs on a shared machine differed by more than the effect);
the price is that the viewers' own CPU also slows the plain gateway a little, which makes the
difference, if anything, smaller than it is. The two clients run in a process of their own,
as a browser and the Foxglove app do, so their work does not count against the subscribers
that time the gateways; timing starts ``--warmup`` seconds after both gateways have an
attitude and the clients receive. Latency as in bench_gateway: the newest sample's host time
to the subscriber's callback, and the gateway's share (serial read to callback).
``--repeat N`` makes N such runs (which gateway starts first alternates); figures are medians
over the runs, ``delta_ms`` the median of the runs' differences (on minus off).
Printed:

    viz.latency p99_ms_off=N p99_ms_on=M delta_ms=D
    viz.latency_in_gateway p99_ms_off=N p99_ms_on=M delta_ms=D
    viz.latency p50_ms_off=N p50_ms_on=M
    viz.cpu percent_off=N percent_on=M   (the gateway and its children: the MCAP writer)
    viz.clients live_events=N foxglove_messages=N mcap_bytes=N

The target: ``delta_ms`` (p99 on minus off) within 1 ms. ``--on mcap,foxglove,live`` chooses
what is on (default all three); ``--each`` adds one run of each alone per repeat and prints
``viz.each on=NAME p99_delta_ms=D in_gateway_delta_ms=D cpu_delta_percent=C`` for each (each
alone beside a plain gateway). ``--duration S`` (default 30) per run.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib.util
import json
import signal
import statistics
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


VIEWERS = ("mcap", "foxglove", "live")


class _Clients:
    """The page's stream and a Foxglove subscriber (port 0: not that one), on threads."""

    def __init__(self, http_port: int, fox_port: int) -> None:
        self.live_events = 0
        self.fox_messages = 0
        self._stop = threading.Event()
        self._threads = []
        if http_port:
            self._threads.append(threading.Thread(target=self._live, args=(http_port,)))
        if fox_port:
            self._threads.append(threading.Thread(target=lambda: asyncio.run(self._fox(fox_port))))
        for t in self._threads:
            t.daemon = True
        self.wanted = (bool(http_port), bool(fox_port))

    def receiving(self) -> bool:
        live, fox = self.wanted
        return (not live or self.live_events > 0) and (not fox or self.fox_messages > 0)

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


def clients_main(http_port: int, fox_port: int) -> int:
    """The clients' process: ``ready`` once both receive, the counts as JSON at stdin's end."""
    clients = _Clients(http_port, fox_port)
    clients.start()
    deadline = time.monotonic() + 300  # as long as the bench waits for the gateway
    while not clients.receiving() and time.monotonic() < deadline:
        time.sleep(0.1)
    print("ready" if clients.receiving() else "not receiving", flush=True)
    sys.stdin.read()  # the bench closes it when the run ends
    clients.stop()
    print(json.dumps({"live_events": clients.live_events, "fox": clients.fox_messages}))
    return 0


class _Side:
    """One gateway of a run: its simulated board, its process, its clients, its latencies."""

    def __init__(self, args: argparse.Namespace, on: frozenset[str], tmp: Path, n: int) -> None:
        self.on = on
        self.http_port, zenoh_port, fox_port = (_bg._free_port() for _ in range(3))
        self.endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        self.latencies: list[float] = []
        self.host_latencies: list[float] = []
        self.mcap = tmp / f"bench{n}.mcap"
        self.sim = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "sim", "--pty", "--scenario", args.scenario,
             "--seed", "1", "--rate", "5000", "--batch", "10"],
            cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.sim.stdout is not None
        pty_path = self.sim.stdout.readline().strip()
        config_file = tmp / "bench.toml"
        config_file.touch()  # an explicit --config must exist
        cmd = [
            sys.executable, "-m", "gateway.cli", "run", "--port", pty_path,
            "--device", "bench", "--http", f"127.0.0.1:{self.http_port}",
            "--zenoh-listen", self.endpoint, "--config", str(config_file),
            "--log-level", "WARNING",
        ]  # fmt: skip
        if "mcap" in on:
            cmd += ["--record-mcap", str(self.mcap)]
        if "foxglove" in on:
            cmd += ["--foxglove", f"127.0.0.1:{fox_port}"]
        self.gateway = subprocess.Popen(cmd, cwd=ROOT)
        self.clients: subprocess.Popen[str] | None = None
        if on & {"foxglove", "live"}:
            self.clients = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--clients",
                 str(self.http_port if "live" in on else 0),
                 str(fox_port if "foxglove" in on else 0)],
                cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
        self.out: dict[str, Any] = {}
        self._cpu0 = 0.0

    def on_imu(self, received: float, payload: bytes) -> None:
        from gateway.imu_codec import decode_imu

        batch = decode_imu(payload)
        self.latencies.append(received - float(batch.t_host[-1]))
        self.host_latencies.append(received - batch.t_read_host)

    def wait_ready(self) -> None:
        _bg._wait_attitude(self.http_port, 300.0)  # the gateway starts in the background
        if self.clients is not None:
            assert self.clients.stdout is not None
            said = self.clients.stdout.readline().strip()
            if said != "ready":
                print(f"viz.warning clients {said or 'gone'} ({sorted(self.on)})", file=sys.stderr)

    def _cpu_s(self) -> float:
        """The gateway's CPU and its children's (the MCAP writer runs in one)."""
        pid = self.gateway.pid
        total = _bg._proc_cpu_s(pid)
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(OSError):
                for child in (task / "children").read_text().split():
                    with contextlib.suppress(OSError):
                        total += _bg._proc_cpu_s(int(child))
        return total

    def begin(self) -> None:
        self._cpu0 = self._cpu_s()

    def end(self, span_s: float) -> None:
        self.out["cpu"] = 100 * (self._cpu_s() - self._cpu0) / span_s
        if self.clients is not None:
            counts, _ = self.clients.communicate(timeout=30)
            got = json.loads(counts.strip().splitlines()[-1])
            self.out["live_events"], self.out["fox"] = got["live_events"], got["fox"]

    def close(self) -> None:
        if self.clients is not None and self.clients.poll() is None:
            self.clients.kill()
            self.clients.wait()
        for proc in (self.gateway, self.sim):
            proc.send_signal(signal.SIGINT if proc is self.sim else signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
        self.out["mcap_bytes"] = self.mcap.stat().st_size if self.mcap.exists() else 0
        lat, host = np.asarray(self.latencies) * 1e3, np.asarray(self.host_latencies) * 1e3
        nan = float("nan")
        self.out["p50"], self.out["p99"] = (
            np.percentile(lat, q) if lat.size else nan for q in (50, 99)
        )
        self.out["host_p99"] = np.percentile(host, 99) if host.size else nan


def _run(args: argparse.Namespace, configs: list[frozenset[str]]) -> list[dict[str, Any]]:
    """One gateway per entry of ``configs``, all at once, measured over the same seconds."""
    import zenoh

    recording = threading.Event()
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        sides: list[_Side] = []
        for n, on in enumerate(configs):
            folder = Path(tmp) / str(n)
            folder.mkdir()
            sides.append(_Side(args, on, folder, n))
            stack.callback(sides[-1].close)
        for side in sides:
            config = zenoh.Config()
            config.insert_json5("mode", '"client"')
            config.insert_json5("connect/endpoints", json.dumps([side.endpoint]))
            config.insert_json5("connect/timeout_ms", "-1")
            config.insert_json5("scouting/multicast/enabled", "false")
            session = stack.enter_context(zenoh.open(config))

            def on_imu(sample: zenoh.Sample, side: _Side = side) -> None:
                received = time.time()
                if recording.is_set():
                    side.on_imu(received, sample.payload.to_bytes())

            stack.enter_context(session.declare_subscriber("stabplat/bench/imu", on_imu))
        for side in sides:
            side.wait_ready()
        time.sleep(args.warmup)
        wall0 = time.monotonic()
        for side in sides:
            side.begin()
        recording.set()
        time.sleep(args.duration)
        recording.clear()
        span = time.monotonic() - wall0
        for side in sides:
            side.end(span)
    return [side.out for side in sides]


def _median(runs: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(r[key] for r in runs))


def _delta(pairs: list[tuple[dict[str, Any], dict[str, Any]]], key: str) -> float:
    return float(statistics.median(on[key] - off[key] for off, on in pairs))


def main(argv: list[str]) -> int:
    if argv[:1] == ["--clients"]:
        return clients_main(int(argv[1]), int(argv[2]))
    parser = argparse.ArgumentParser(prog="stabplat bench viz", description=__doc__)
    parser.add_argument("--duration", type=float, default=30.0, help="measured seconds per run")
    parser.add_argument("--warmup", type=float, default=3.0, help="s after first attitude")
    parser.add_argument("--scenario", default="ship", help="simulator scenario")
    parser.add_argument("--repeat", type=int, default=1, help="off/on pairs (alternating order)")
    parser.add_argument("--on", default=",".join(VIEWERS), help="what is on: mcap,foxglove,live")
    parser.add_argument("--each", action="store_true", help="also one run of each alone")
    args = parser.parse_args(argv)
    on = frozenset(args.on.split(","))
    if not on or on - set(VIEWERS):
        parser.error(f"--on takes some of {','.join(VIEWERS)}")
    pairs: list[tuple[dict[str, Any], dict[str, Any]]] = []
    alone: dict[str, list[tuple[dict[str, Any], dict[str, Any]]]] = {n: [] for n in VIEWERS}
    off = frozenset[str]()

    def pair(viewers: frozenset[str], i: int) -> tuple[dict[str, Any], dict[str, Any]]:
        if i % 2:  # which one starts first alternates
            run_on, run_off = _run(args, [viewers, off])
        else:
            run_off, run_on = _run(args, [off, viewers])
        return run_off, run_on

    for i in range(args.repeat):
        pairs.append(pair(on, i))
        if args.each:
            for name in VIEWERS:
                alone[name].append(pair(frozenset({name}), i))
    offs, ons = [p[0] for p in pairs], [p[1] for p in pairs]
    print(
        f"viz.latency p99_ms_off={_median(offs, 'p99'):.3f} p99_ms_on={_median(ons, 'p99'):.3f} "
        f"delta_ms={_delta(pairs, 'p99'):.3f}"
    )
    print(
        f"viz.latency_in_gateway p99_ms_off={_median(offs, 'host_p99'):.3f} "
        f"p99_ms_on={_median(ons, 'host_p99'):.3f} delta_ms={_delta(pairs, 'host_p99'):.3f}"
    )
    print(f"viz.latency p50_ms_off={_median(offs, 'p50'):.3f} p50_ms_on={_median(ons, 'p50'):.3f}")
    print(f"viz.cpu percent_off={_median(offs, 'cpu'):.1f} percent_on={_median(ons, 'cpu'):.1f}")
    last = ons[-1]
    print(
        f"viz.clients live_events={last.get('live_events', 0)} "
        f"foxglove_messages={last.get('fox', 0)} mcap_bytes={last['mcap_bytes']}"
    )
    for name, each in alone.items():
        if each:
            print(
                f"viz.each on={name} p99_delta_ms={_delta(each, 'p99'):.3f} "
                f"in_gateway_delta_ms={_delta(each, 'host_p99'):.3f} "
                f"cpu_delta_percent={_delta(each, 'cpu'):.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
