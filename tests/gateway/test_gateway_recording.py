"""Recordings with real parts: record the built-in simulator's bytes, replay them through the
same transport -> decoder -> estimator -> REST/Zenoh path, and get what the live run got.
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from gateway_helpers import make_settings, serve, wait_for

from gateway.errors import RecordingError
from gateway.feedback import FeedbackGate
from gateway.recording import (
    CHUNK_GAP,
    CHUNK_RX,
    MAGIC,
    Recorder,
    RecordingReader,
    ReplayTransport,
    parse_replay_port,
)
from gateway.run_cli import cli_overrides, register
from gateway.service import Gateway

ROOT = Path(__file__).resolve().parents[2]
LIVE_S = 4.0


@dataclass
class LiveRun:
    path: Path
    decoder: dict[str, int]
    samples: int
    estimates: int
    attitude: Any  # gateway.models.Attitude at the end of the live run
    chunks: int


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> LiveRun:
    """A few seconds of the built-in simulator (moving: ship scenario), recorded."""
    tmp = tmp_path_factory.mktemp("rec")
    path = tmp / "live.stabrec"
    settings = make_settings(tmp, device="live", record={"file": str(path)})
    with Gateway(settings, zenoh=False) as gw:
        wait_for(lambda: gw.attitude() is not None, timeout=20)
        time.sleep(LIVE_S)
    # read after the gateway stopped: the recorder has written every read the pipeline saw
    stats = gw.stats()
    assert stats.publishers["recorder"]["dropped"] == 0
    assert stats.decoder["frames_ok"] > 500
    with RecordingReader(path) as reader:
        chunks = sum(1 for _ in reader)
    return LiveRun(
        path, stats.decoder, gw.pipeline.counters.samples, gw.pipeline.counters.estimates,
        gw.attitude(), chunks,
    )  # fmt: skip


def _replay_settings(tmp_path: Path, port: str, **extra: Any):  # type: ignore[no-untyped-def]
    return make_settings(tmp_path, serial={"port": port}, **extra)


def test_replay_reproduces_the_live_decoder_counters_and_attitude(
    tmp_path: Path, live: LiveRun
) -> None:
    settings = _replay_settings(tmp_path, f"replay:{live.path}?speed=0")
    assert settings.device_name == "live"  # the file's stem
    with Gateway(settings, zenoh=False) as gw:
        wait_for(lambda: gw.link.ended, timeout=30)
        health = gw.health()
        stats = gw.stats()
        attitude = gw.attitude()
    assert stats.decoder == live.decoder  # the very bytes, through the same decoder
    assert gw.pipeline.counters.samples == live.samples
    assert gw.pipeline.counters.estimates == live.estimates  # same reads, same blocks
    assert attitude is not None and live.attitude is not None
    assert attitude.t_board_s == live.attitude.t_board_s
    assert np.allclose(attitude.q, live.attitude.q, rtol=0, atol=1e-12)
    assert np.allclose(attitude.euler_deg, live.attitude.euler_deg, rtol=0, atol=1e-9)
    assert not health.ok and health.link_up is False
    assert "link down: recording ended" in health.reasons
    assert stats.link["ended"] is True and stats.link["connects"] == 1
    assert stats.commands["heartbeats"] == 0 and stats.commands["sent"] == 0


def test_replay_serves_rest_and_zenoh_and_refuses_commands(tmp_path: Path, live: LiveRun) -> None:
    settings = _replay_settings(tmp_path, f"replay:{live.path}", device="replayed")  # speed 1
    with serve(settings) as served:
        c = served.client
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", json.dumps([served.zenoh_endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        received: list[dict[str, Any]] = []
        lock = threading.Lock()

        def on_attitude(sample: zenoh.Sample) -> None:
            with lock:
                received.append(json.loads(sample.payload.to_bytes()))

        with zenoh.open(config) as session:
            session.declare_subscriber("stabplat/replayed/attitude", on_attitude)
            health = wait_for(lambda: (h := c.get("/health")).status_code == 200 and h.json())
            assert health["link"].startswith("replay:")
            r = c.put("/setpoint", json={"mode": "angle", "pitch": {"angle_deg": 5.0}})
            assert r.status_code == 503 and "recording" in r.json()["detail"], r.text
            r = c.put("/setpoint", json={"mode": "angle", "pitch": {"angle_deg": 80.0}})
            assert r.status_code == 422  # validation still comes first
            assert c.post("/mode", json={"action": "arm"}).status_code == 503
            # paced to the recorded time: still playing a moment later
            time.sleep(1.0)
            assert c.get("/health").status_code == 200
            ended = wait_for(
                lambda: (h := c.get("/health")).status_code == 503 and h.json(),
                timeout=LIVE_S + 20,
            )
            with lock:
                messages = list(received)
        state = c.get("/state").json()
    assert "link down: recording ended" in ended["reasons"]
    assert len(messages) >= 20 and {m["device"] for m in messages} == {"replayed"}
    assert live.attitude is not None
    assert state["attitude"]["t_board_s"] == live.attitude.t_board_s
    assert np.allclose(state["attitude"]["q"], live.attitude.q, atol=1e-12)


def _write_recording(path: Path, chunks: list[tuple[float, int, bytes]], cut: int = 0) -> None:
    meta = b"{}"
    data = MAGIC + struct.pack("<HHId", 1, 0, len(meta), 1.7e9) + meta
    for t, kind, payload in chunks:
        data += struct.pack("<QB3xI", round(t * 1e6), kind, len(payload)) + payload
    path.write_bytes(data[: len(data) - cut])


def test_replay_is_paced_by_the_chunk_times_and_the_speed(tmp_path: Path) -> None:
    path = tmp_path / "paced.stabrec"
    _write_recording(path, [(5.0, CHUNK_RX, b"a"), (5.3, CHUNK_RX, b"b"), (5.6, CHUNK_RX, b"c")])
    for speed, span in ((1.0, 0.6), (2.0, 0.3)):
        transport = ReplayTransport(RecordingReader(path), speed)
        t0 = time.monotonic()
        got, times = b"", []
        while len(got) < 3:
            data = transport.read(4096, 0.05)
            if data:
                got += data
                times.append(time.monotonic() - t0)
        transport.close()
        assert got == b"abc"
        assert times[0] < span / 2  # the first chunk at once, not 5 s in
        assert times[2] >= span * 0.95


def test_missing_or_malformed_recordings_get_a_clear_error_not_a_crash(tmp_path: Path) -> None:
    bad = tmp_path / "bad.stabrec"
    bad.write_bytes(b"definitely not a recording")
    truncated = tmp_path / "cut.stabrec"
    _write_recording(truncated, [(0.0, CHUNK_RX, b"x" * 100), (0.01, CHUNK_RX, b"y" * 100)], 10)
    with pytest.raises(RecordingError, match="No such file"):
        RecordingReader(tmp_path / "absent.stabrec")
    with pytest.raises(RecordingError, match="bad magic"):
        RecordingReader(bad)
    cases = {
        tmp_path / "absent.stabrec": "cannot open recording",
        bad: "not a stabplat recording",
        truncated: "recording ended (last chunk truncated)",
    }
    for path, reason in cases.items():
        settings = _replay_settings(tmp_path, f"replay:{path}?speed=0")
        with Gateway(settings, zenoh=False) as gw:
            wait_for(lambda: gw.link.ended, timeout=10)  # noqa: B023
            health = gw.health()
        assert not health.ok and any(reason in r for r in health.reasons), health.reasons
    with pytest.raises(ValueError, match="speed"):
        parse_replay_port("replay:x.stabrec?speed=fast")
    with pytest.raises(ValueError, match="unknown option"):
        parse_replay_port("replay:x.stabrec?loop=1")
    # the command line says so (one line on stderr) and exits 2 before starting anything
    (tmp_path / "s.toml").touch()  # a --config file must exist
    result = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run", "--port", f"replay:{bad}",
         "--config", str(tmp_path / "s.toml")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert "not a stabplat recording" in result.stderr and "Traceback" not in result.stderr
    (tmp_path / "a_file").write_text("")
    result = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run", "--record",
         str(tmp_path / "a_file" / "x.stabrec"), "--config", str(tmp_path / "s.toml")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and "cannot record to" in result.stderr, result.stderr


def test_recorder_never_blocks_and_counts_what_it_drops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "slow.stabrec"
    recorder = Recorder(path, queue_reads=16)
    gate = threading.Event()
    real_write = recorder._write_chunk  # noqa: SLF001

    def slow_disk(*args: Any) -> None:
        gate.wait()
        real_write(*args)

    monkeypatch.setattr(recorder, "_write_chunk", slow_disk)
    with recorder:
        t0 = time.monotonic()
        for i in range(500):
            recorder.submit_raw(bytes([i % 256]) * 10, time.monotonic())
        assert time.monotonic() - t0 < 0.5  # the reader thread never waits for the disk
        gate.set()
        time.sleep(0.1)
        recorder.submit_raw(b"last", time.monotonic())  # carries the gap marker in
    counters = recorder.counters()
    assert counters["dropped"] >= 500 - 17 and counters["queued"] == 0
    with RecordingReader(path) as reader:
        chunks = list(reader)
    rx = [c for c in chunks if c.kind == CHUNK_RX]
    gaps = [struct.unpack("<QQ", c.data) for c in chunks if c.kind == CHUNK_GAP]
    assert len(rx) == 501 - counters["dropped"] == counters["handled"] and rx[-1].data == b"last"
    assert sum(g[0] for g in gaps) == counters["dropped"]
    assert sum(g[1] for g in gaps) == counters["dropped_bytes"] == 10 * counters["dropped"]


def test_recorder_rotates_by_size_and_keeps_a_bounded_number_of_parts(tmp_path: Path) -> None:
    path = tmp_path / "ring.stabrec"
    path.write_bytes(b"an older recording")  # rotated away at start, not overwritten
    with Recorder(path, max_bytes=2000, keep=2) as recorder:
        for _ in range(100):
            recorder.submit_raw(b"z" * 100, time.monotonic())
    parts = sorted(p.name for p in tmp_path.iterdir())
    assert parts == ["ring.stabrec", "ring.stabrec.1", "ring.stabrec.2"]
    assert recorder.counters()["parts"] == 7  # 100 chunks of 116 bytes, 16 per part
    for name in parts:
        assert (tmp_path / name).stat().st_size <= 2000
        with RecordingReader(tmp_path / name) as reader:  # every part replays on its own
            assert all(c.data == b"z" * 100 for c in reader)
            assert reader.header.metadata["part"] >= recorder.counters()["parts"] - 3


def test_record_flag_maps_onto_settings(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["run", "--record", str(tmp_path / "r.stabrec")])
    assert cli_overrides(args)["record"] == {"file": str(tmp_path / "r.stabrec")}


def test_drift_correction_switches_on_and_off_live(tmp_path: Path) -> None:
    settings = make_settings(
        tmp_path,
        publish={"drift_hz": 5.0},
        commands={"send_drift_correction": False, "send_attitude_reference": False},
    )
    with Gateway(settings, zenoh=False) as gw:
        # a wide drift gate, so that the estimate is trusted within seconds
        gw.feedback_gate = FeedbackGate(max_drift_sigma_dps=0.05)
        board = gw.sim_board
        assert board is not None
        wait_for(lambda: gw.attitude() is not None, timeout=20)
        time.sleep(0.5)
        assert gw.stats().publishers["drift-correction"]["submitted"] == 0
        assert np.all(board.engine.drift_correction == 0.0)
        gw.patch_config({"commands": {"send_drift_correction": True}})
        wait_for(lambda: np.any(board.engine.drift_correction != 0.0), timeout=20)
        gw.patch_config({"commands": {"send_drift_correction": False}})
        wait_for(lambda: np.all(board.engine.drift_correction == 0.0), timeout=10)  # cleared
        time.sleep(0.2)
        before = gw.stats().publishers["drift-correction"]["submitted"]
        time.sleep(0.5)
        assert gw.stats().publishers["drift-correction"]["submitted"] == before
