"""Zenoh with real sessions on loopback: publishers, queryables, setpoint subscriber, liveliness.

The subscriber runs in a separate process (the example in examples/, in client mode).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from gateway_fakes import FakeBoard
from gateway_helpers import make_settings, wait_for

from gateway.imu_codec import IMU_ENCODING, decode_imu
from gateway.service import Gateway
from protocol import Setpoint

ROOT = Path(__file__).resolve().parents[2]


def client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@pytest.fixture
def gateway(tmp_path: Path):  # type: ignore[no-untyped-def]
    settings = make_settings(tmp_path, device="bench1", publish={"attitude_hz": 50})
    board = FakeBoard()
    with Gateway(settings, source=(lambda: board, "fake", None)) as gw:
        gw.test_board = board  # type: ignore[attr-defined]
        yield gw


def test_separate_client_process_receives_attitude(gateway: Gateway) -> None:
    endpoint = gateway.settings.zenoh.listen[0]
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "subscribe_attitude.py"),
            "--connect",
            endpoint,
            "--json",
            "--count",
            "5",
            "--timeout",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(lines) == 5, proc.stderr
    for msg in lines:
        assert msg["device"] == "bench1"
        assert len(msg["q"]) == 4 and abs(np.linalg.norm(msg["q"]) - 1) < 1e-6
        assert msg["clock"]["offset_s"] > 1e9  # a Unix time
        # board tick -> host time -> receipt: a small positive delay on one machine
        assert -0.05 < msg["_received"] - msg["t_host"] < 1.0, lines


def test_encodings_imu_queryables_liveliness(gateway: Gateway) -> None:
    endpoint = gateway.settings.zenoh.listen[0]
    with client(endpoint) as session:
        # a ring channel: a full FIFO channel would block the session for every other key
        with (
            session.declare_subscriber(
                "stabplat/bench1/imu", zenoh.handlers.RingChannel(16)
            ) as imu,
            session.declare_subscriber("stabplat/bench1/health") as health,
        ):
            sample = wait_for(imu.try_recv, timeout=10)
            assert str(sample.encoding) == IMU_ENCODING
            batch = decode_imu(sample.payload.to_bytes())
            assert batch.gyro.shape[1] == 3 and batch.acc.shape[1] == 6
            assert np.allclose(batch.acc[:, 4:], 9.80665, atol=0.1)  # level: z pair reads +g
            assert np.all(np.diff(batch.t_board_s) > 0)
            h = wait_for(health.try_recv, timeout=10)
            assert str(h.encoding) == "application/json"
            assert json.loads(h.payload.to_bytes())["link_up"] is True
        replies = list(session.get("stabplat/bench1/config", timeout=5))
        assert replies and replies[0].ok is not None
        config = json.loads(replies[0].ok.payload.to_bytes())
        assert config["publish"]["attitude_hz"] == 50
        replies = list(session.get("stabplat/bench1/state", timeout=5))
        assert replies and replies[0].ok is not None
        state = json.loads(replies[0].ok.payload.to_bytes())
        assert state["device"] == "bench1" and state["attitude"] is not None
        tokens = list(session.liveliness().get("stabplat/*/alive", timeout=5))
        assert [str(r.ok.key_expr) for r in tokens if r.ok] == ["stabplat/bench1/alive"]


def test_setpoint_over_zenoh_is_acked_on_cmd_result(gateway: Gateway) -> None:
    endpoint = gateway.settings.zenoh.listen[0]
    board: FakeBoard = gateway.test_board  # type: ignore[attr-defined]
    with (
        client(endpoint) as session,
        session.declare_subscriber("stabplat/bench1/cmd/result") as results,
    ):
        time.sleep(0.5)  # let the subscription propagate
        pub = session.declare_publisher(
            "stabplat/bench1/cmd/setpoint", congestion_control=zenoh.CongestionControl.BLOCK
        )
        pub.put(json.dumps({"mode": "angle", "pitch": {"angle_deg": 99}}))
        refused = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert refused["ok"] is False and "pitch.angle_deg=99" in refused["detail"]
        pub.put(json.dumps({"mode": "angle", "pitch": {"angle_deg": 5}}))
        accepted = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert accepted["ok"] is True
        pub.undeclare()
    sent = [m for m in board.non_heartbeats() if isinstance(m, Setpoint)]
    assert len(sent) == 1
    assert gateway.commanded is not None and gateway.commanded.pitch.angle_deg == 5


def test_one_subscriber_sees_every_gateway(tmp_path: Path) -> None:
    """Gateway a listens (router); gateway b joins it as a client; the example sees both."""
    from gateway_helpers import free_port

    a_endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings_a = make_settings(tmp_path / "a", device="a", zenoh={"listen": [a_endpoint]})
    settings_b = make_settings(
        tmp_path / "b", device="b", zenoh={"mode": "client", "listen": [], "connect": [a_endpoint]}
    )
    board_a, board_b = FakeBoard(), FakeBoard()
    with (
        Gateway(settings_a, source=(lambda: board_a, "fake-a", None)),
        Gateway(settings_b, source=(lambda: board_b, "fake-b", None)),
    ):
        proc = subprocess.run(
            [sys.executable, str(ROOT / "examples" / "subscribe_attitude.py"),
             "--connect", a_endpoint, "--json", "--count", "60", "--timeout", "30"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    devices = {json.loads(line)["device"] for line in proc.stdout.splitlines()}
    assert devices == {"a", "b"}, proc.stderr


def test_a_failing_imu_encoder_costs_the_pipeline_nothing(
    gateway: Gateway, monkeypatch: pytest.MonkeyPatch
) -> None:
    """imu goes out on the reader thread; an error there is counted, and the samples still
    reach the estimator and the other publishers."""
    import gateway.zenoh_bridge as bridge

    def broken(*args: object) -> bytes:
        raise RuntimeError("encoder bug")

    monkeypatch.setattr(bridge, "encode_imu", broken)
    endpoint = gateway.settings.zenoh.listen[0]
    with (
        client(endpoint) as session,  # imu and attitude are built only for a subscriber
        session.declare_subscriber("stabplat/bench1/imu", zenoh.handlers.RingChannel(4)),
        session.declare_subscriber("stabplat/bench1/attitude", zenoh.handlers.RingChannel(4)),
    ):
        wait_for(lambda: gateway.zenoh.matched["imu"] and gateway.zenoh.matched["attitude"])
        before = gateway.pipeline.counters.estimates
        wait_for(lambda: gateway.zenoh.put_errors["imu"] >= 5, timeout=10.0)
        wait_for(lambda: gateway.pipeline.counters.estimates >= before + 5, timeout=10.0)
        assert gateway.pipeline.counters.estimator_errors == 0
        published = gateway.zenoh.published["attitude"]
        wait_for(lambda: gateway.zenoh.published["attitude"] > published, timeout=10.0)


def test_telemetry_is_built_and_put_only_while_a_subscriber_matches(gateway: Gateway) -> None:
    """With nobody subscribed, attitude, imu and servo are paced but neither built nor put
    (counted as unmatched); a subscriber gets them, and once it leaves they stop again. REST's
    /state still holds the newest attitude, built on request."""
    bridge = gateway.zenoh
    keys = ("attitude", "imu", "servo")
    wait_for(lambda: all(bridge.unmatched[k] > 0 for k in keys), timeout=10.0)
    assert not any(bridge.matched[k] for k in keys)
    published = {k: bridge.published[k] for k in keys}
    time.sleep(0.3)
    assert {k: bridge.published[k] for k in keys} == published  # nothing put meanwhile
    assert json.loads(gateway.state_json())["attitude"] is not None
    endpoint = gateway.settings.zenoh.listen[0]
    with client(endpoint) as session:
        subscribers = [
            session.declare_subscriber(f"stabplat/bench1/{k}", zenoh.handlers.RingChannel(4))
            for k in keys
        ]
        wait_for(lambda: all(bridge.matched[k] for k in keys), timeout=10.0)
        for key, subscriber in zip(keys, subscribers, strict=True):
            sample = wait_for(subscriber.try_recv, timeout=10.0)
            assert str(sample.key_expr) == f"stabplat/bench1/{key}"
        assert all(bridge.published[k] > published[k] for k in keys)
        for subscriber in subscribers:
            subscriber.undeclare()
        wait_for(lambda: not any(bridge.matched[k] for k in keys), timeout=10.0)
    time.sleep(0.1)  # a put under way when the status changed
    unmatched = {k: bridge.unmatched[k] for k in keys}
    published = {k: bridge.published[k] for k in keys}
    wait_for(lambda: all(bridge.unmatched[k] > unmatched[k] for k in keys), timeout=10.0)
    assert {k: bridge.published[k] for k in keys} == published
    counters = gateway.stats().publishers["zenoh/attitude"]
    assert counters["unmatched"] >= unmatched["attitude"] and counters["published"] > 0


def test_the_session_opens_without_waiting_for_peers_it_cannot_scout() -> None:
    # zenoh.open waits scouting/delay (500 ms by default) for multicast-scouted peers: with
    # multicast off (the default) none can come, and the wait was a fifth of a warm start
    from gateway.settings import ZenohSettings
    from gateway.zenoh_bridge import zenoh_config

    assert zenoh_config(ZenohSettings()).get_json("scouting/delay") == "0"
    assert zenoh_config(ZenohSettings(multicast_scouting=True)).get_json("scouting/delay") in (
        "null",
        "500",
    )
