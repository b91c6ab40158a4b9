"""Pure parts: tick unwrapping and the clock map, the imu codec, listener queues, schemas."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.imu_codec import decode_imu, encode_imu
from gateway.pipeline import QueuedListener
from gateway.schemas import SCHEMAS, schema_documents, write_schemas
from gateway.timesync import TickClock, TickUnwrapper

ROOT = Path(__file__).resolve().parents[2]


def test_unwrap_across_the_32_bit_wrap() -> None:
    u = TickUnwrapper()
    a = u.unwrap(np.array([2**32 - 400, 2**32 - 200], dtype=np.uint32))
    b = u.unwrap(np.array([0, 200, 400], dtype=np.uint32))
    assert list(np.diff(np.concatenate([a, b]))) == [200] * 4
    assert a[0] == 2**32 - 400 and u.resets == 0


def test_a_board_restart_counts_and_stays_monotonic() -> None:
    u = TickUnwrapper()
    u.unwrap(np.array([10_000_000, 10_000_200], dtype=np.uint32))
    out = u.unwrap(np.array([5, 205], dtype=np.uint32))
    assert u.resets == 1 and out[0] >= 10_000_200 and out[1] - out[0] == 200


@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=12), min_size=1,
             max_size=8),
)
@settings(max_examples=300, deadline=None)
def test_unwrap_equals_the_per_sample_rule(start: int, frames: list[list[int]]) -> None:
    """Whatever the frames (forward steps, wraps inside a frame, restarts), the unwrapper gives
    what the per-sample rule gives: each step modulo 2^32, a step of half the range or more is
    a restart taken as zero."""
    u = TickUnwrapper()
    got = np.concatenate(
        [u.unwrap(np.array([start], dtype=np.uint32))]
        + [u.unwrap(np.array(f, dtype=np.uint32)) for f in frames]
    )
    want, prev, resets = [start], start, 0
    for frame in frames:
        backwards = False
        for tick in frame:
            step = (tick - prev) % 2**32
            if step >= 2**31:
                backwards, step = True, 0
            want.append(want[-1] + step)
            prev = tick
        resets += backwards
    assert got.tolist() == want and u.resets == resets


def test_clock_map_recovers_offset_and_drift_from_delayed_arrivals() -> None:
    rng = np.random.default_rng(1)
    clock = TickClock()
    offset, drift_ppm = 1234.5, 80.0
    for i in range(40_000):  # 40 s of frames every ms
        board = i * 1e-3
        true_host = board * (1 + drift_ppm * 1e-6) + offset
        est = clock.observe(board, true_host + 0.0005 + rng.exponential(0.002))
    assert est.drift_ppm == pytest.approx(drift_ppm, abs=5.0)
    # the map sits on the lower envelope: the fixed 0.5 ms transit is inside the offset
    assert est.host_time(40.0) == pytest.approx(40.0 * (1 + 80e-6) + offset + 0.0005, abs=3e-4)


def test_clock_map_first_estimate_is_immediate_and_reset_forgets() -> None:
    clock = TickClock()
    assert clock.observe(5.0, 105.01).offset_s == pytest.approx(100.01)
    assert clock.observe(5.1, 105.102).offset_s == pytest.approx(100.002)
    clock.reset()
    assert clock.estimate.bins == 0 and clock.estimate.offset_s == 0.0


def test_imu_codec_round_trip_and_rejects_foreign_payloads() -> None:
    rng = np.random.default_rng(2)
    n = 37
    t = 12.0 + np.arange(n, dtype=np.float64) * 2e-4
    gyro, acc, gimbal = rng.normal(size=(n, 3)), rng.normal(size=(n, 6)), rng.normal(size=(n, 3))
    payload = encode_imu(99, t, gyro, acc, gimbal, 1.7e9, -3.5, 1.7e9 + 12.5)
    assert len(payload) == 48 + n * 13 * 4
    b = decode_imu(payload)
    assert b.seq == 99 and b.dt_s == pytest.approx(2e-4) and b.t_read_host == 1.7e9 + 12.5
    assert np.allclose(b.t_board_s, t, atol=1e-6)
    assert np.allclose(b.gyro, gyro, rtol=1e-6) and np.allclose(b.acc, acc, rtol=1e-6)
    assert np.allclose(b.gimbal, gimbal, rtol=1e-6)
    assert b.t_host[0] == pytest.approx(12.0 * (1 - 3.5e-6) + 1.7e9)
    for bad in (b"", payload[:-4], b"XXXX" + payload[4:], json.dumps({}).encode()):
        with pytest.raises(ValueError):
            decode_imu(bad)


def test_full_listener_queue_drops_oldest_and_counts() -> None:
    gate = threading.Event()
    seen: list[int] = []

    def handle(item: object) -> None:
        gate.wait()
        seen.append(item)  # type: ignore[arg-type]

    listener = QueuedListener("slow", handle, maxsize=8)  # type: ignore[arg-type]
    listener.start()
    t0 = time.monotonic()
    for i in range(100):
        listener.submit(i)  # type: ignore[arg-type]
    assert time.monotonic() - t0 < 0.5  # never blocks the caller
    gate.set()
    listener.stop()
    c = listener.counters()
    assert c["submitted"] == 100 and c["dropped"] >= 100 - 8 - 1
    assert seen[-1] == 99  # the newest survive
    assert c["handled"] + c["dropped"] == 100


def test_listener_errors_are_counted_not_fatal() -> None:
    def handle(item: object) -> None:
        raise RuntimeError("consumer bug")

    listener = QueuedListener("buggy", handle)  # type: ignore[arg-type]
    listener.start()
    for i in range(5):
        listener.submit(i)  # type: ignore[arg-type]
    time.sleep(0.2)
    listener.stop()
    assert listener.errors == 5


def test_schemas_in_docs_are_current() -> None:
    assert write_schemas(ROOT / "docs" / "schemas", check=True) == [], (
        "run: python -m gateway.schemas"
    )
    docs = schema_documents()
    assert set(docs) == {f"{k}.json" for k in SCHEMAS}
    setpoint = json.loads(docs["setpoint.json"])
    assert setpoint["properties"]["mode"]["$ref"].endswith("SetpointMode")
    assert "additionalProperties" in json.dumps(setpoint)


def test_the_documented_configuration_table_is_current() -> None:
    from gateway.settings import settings_table

    assert settings_table() in (ROOT / "docs" / "gateway.md").read_text(encoding="utf-8")


def test_clock_map_follows_a_clock_step_within_seconds() -> None:
    rng = np.random.default_rng(3)
    clock = TickClock()
    for i in range(30_000):
        board = i * 1e-3
        est = clock.observe(board, board + 100.0 + rng.exponential(0.001))
    assert est.host_time(30.0) == pytest.approx(130.0, abs=2e-3)
    # the board's clock pauses for 1.5 s (a simulator that skipped its backlog, a reset)
    for i in range(30_000, 40_000):
        board = i * 1e-3
        est = clock.observe(board, board + 101.5 + rng.exponential(0.001))
    assert clock.steps == 1
    assert est.host_time(40.0) == pytest.approx(141.5, abs=5e-3)


def test_the_configuration_table_lives_only_in_docs_gateway_md() -> None:
    from gateway.settings import settings_table

    first_row = settings_table().splitlines()[2]
    assert first_row not in (ROOT / "README.md").read_text(encoding="utf-8")
