"""What the board does, said once: the setpoint in force, board events on Zenoh, 409 remedies.

The built-in simulator (real encoded bytes both ways) behind real uvicorn, an httpx client and
a separate client-mode Zenoh session.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import zenoh
from gateway_helpers import make_settings, serve, wait_for

from gateway.events import CLEAR_FAULTS, BoardEvents
from protocol.messages import BoardMode, Fault, Status


def _client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def _status(mode: BoardMode, faults: Fault = Fault.NONE) -> Status:
    return Status(
        mode=mode,
        faults=faults,
        armed=mode is not BoardMode.DISARMED,
        loop_overruns=0,
        supply_v=24.0,
        temperature_c=30.0,
        firmware_version=(1, 0, 0),
        sample_rate_hz=5000,
        batch_size=10,
    )


def _armed(c: Any) -> None:
    wait_for(lambda: c.get("/health").json()["board_mode"] != "unknown", timeout=30)
    for _ in range(3):  # a machine this loaded may miss an ack (504): arming again is harmless
        if (r := c.post("/mode", json={"action": "arm"})).status_code != 504:
            break
    assert r.status_code == 200, r.text
    wait_for(lambda: c.get("/health").json()["board_mode"] == "neutral")


def _put(c: Any, body: dict[str, Any]) -> Any:
    """PUT /setpoint; on a machine so loaded that a heartbeat was missed since arming
    (HEARTBEAT_LOST latched: 409), clear the faults and try again, a few times."""
    for _ in range(5):
        r = c.put("/setpoint", json=body)
        if r.status_code != 409:
            return r
        assert c.post("/mode", json={"action": "clear_faults"}).status_code == 200
    return r


def test_status_changes_become_one_event_each() -> None:
    events = BoardEvents("unit")
    seen: list[Any] = []
    events.add_sink(seen.append)
    events.observe(_status(BoardMode.DISARMED))
    events.observe(_status(BoardMode.DISARMED))  # nothing new: no event
    events.observe(_status(BoardMode.NEUTRAL, Fault.HEARTBEAT_LOST))
    events.observe(_status(BoardMode.NEUTRAL, Fault.HEARTBEAT_LOST))
    events.observe(_status(BoardMode.NEUTRAL))
    kinds = [(e.kind, e.fault, e.board_mode) for e in seen]
    assert kinds == [
        ("mode", None, "disarmed"),
        ("fault_raised", "HEARTBEAT_LOST", "neutral"),
        ("mode", None, "neutral"),
        ("fault_cleared", "HEARTBEAT_LOST", "neutral"),
    ]
    assert CLEAR_FAULTS in (seen[1].remedy or "")
    assert [e.seq for e in seen] == [1, 2, 3, 4]
    assert events.counts["fault_raised"] == 1 and events.counts["mode"] == 2
    audit = events.publish({"subject": "token:ops", "command": "setpoint", "result": "ok"})
    assert audit.kind == "audit" and audit.record == {
        "subject": "token:ops",
        "command": "setpoint",
        "result": "ok",
    }
    assert seen[-1] is audit


def test_ttl_expiry_clears_the_setpoint_in_force(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, simulator={"scenario": "static"})
    with serve(settings) as served:
        c = served.client
        _armed(c)
        body = {"mode": "angle", "pitch": {"angle_deg": 2.0}, "ttl_s": 0.5}
        assert _put(c, body).status_code == 200
        assert c.get("/setpoint").json()["pitch"]["angle_deg"] == 2.0
        wait_for(lambda: c.get("/state").json()["tracking_error_deg"] is not None)
        wait_for(lambda: c.get("/setpoint").json() is None, timeout=5)
        state = c.get("/state").json()
        assert state["commanded"] is None and state["tracking_error_deg"] is None
        health = c.get("/health").json()
        assert health["board_mode"] == "neutral"
        assert "SETPOINT_EXPIRED" in health["board_faults"]
        assert health["board_events"]["setpoint_cleared"] == 1
        cleared = [e for e in health["recent_events"] if e["kind"] == "setpoint_cleared"]
        assert "ttl" in cleared[0]["message"]
        # the board's ANGLE_LIMIT (f32 radians) is shown as the number it was set to
        wait_for(lambda: c.get("/capabilities").json()["axes"][0]["max_deg"] == 45.0)


def test_heartbeat_loss_is_one_event_on_zenoh_and_a_409_names_the_remedy(
    tmp_path: Path,
) -> None:
    # Pointing feedback off: any command resets the board's heartbeat timer (protocol §8.4),
    # and the 5 Hz attitude references would keep it from ever missing the heartbeats.
    settings = make_settings(
        tmp_path,
        device="ev1",
        simulator={"scenario": "static"},
        commands={"send_attitude_reference": False, "send_drift_correction": False},
    )
    with (
        serve(settings) as served,
        _client(served.zenoh_endpoint) as session,
        session.declare_subscriber("stabplat/ev1/events", zenoh.handlers.FifoChannel(256)) as sub,
    ):
        c = served.client
        _armed(c)
        assert _put(c, {"mode": "angle", "pitch": {"angle_deg": 1.0}}).is_success
        assert c.get("/setpoint").json() is not None
        time.sleep(0.3)  # the subscription reaches the gateway
        while sub.try_recv() is not None:  # what arming and pointing said is not under test
            pass
        # Starve the board of heartbeats: it drops to neutral and latches HEARTBEAT_LOST.
        sender = served.gateway.sender
        sender.heartbeat_hz = 0.5  # a 2 s gap; the board waits 500 ms
        wait_for(lambda: c.get("/setpoint").json() is None, timeout=10)
        assert c.get("/state").json()["tracking_error_deg"] is None
        sender.heartbeat_hz = 10.0  # from the next beat on (within 2 s)
        beats = sender.counters.heartbeats
        wait_for(lambda: sender.counters.heartbeats > beats + 2, timeout=10)
        refused = c.put("/setpoint", json={"mode": "angle", "pitch": {"angle_deg": 1.0}})
        assert refused.status_code == 409
        assert "FAULT_ACTIVE" in refused.text and CLEAR_FAULTS in refused.json()["detail"]
        health = c.get("/health").json()
        assert "HEARTBEAT_LOST" in health["board_faults"] and CLEAR_FAULTS in health["remedy"]
        # the remedy, over Zenoh: cmd/mode takes the body of POST /mode
        with session.declare_subscriber("stabplat/ev1/cmd/result") as results:
            time.sleep(0.3)
            pub = session.declare_publisher(
                "stabplat/ev1/cmd/mode", congestion_control=zenoh.CongestionControl.BLOCK
            )
            pub.put(json.dumps({"action": "clear_faults"}))
            result = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
            pub.undeclare()
        assert result["ok"] is True and result["command"] == "clear_faults"
        wait_for(lambda: "HEARTBEAT_LOST" not in c.get("/health").json()["board_faults"])
        time.sleep(0.5)  # any duplicate would be on its way by now
        events = []
        while (sample := sub.try_recv()) is not None:
            events.append(json.loads(sample.payload.to_bytes()))
    # (a step may latch TORQUE_LIMIT too: that is the servo tuning's business, not this test's)
    raised = [e for e in events if e["kind"] == "fault_raised" and e["fault"] == "HEARTBEAT_LOST"]
    assert len(raised) == 1, events
    assert CLEAR_FAULTS in raised[0]["remedy"] and raised[0]["device"] == "ev1"
    assert any(
        e["kind"] == "mode" and e["previous_mode"] == "angle" and e["board_mode"] == "neutral"
        for e in events
    ), events
    assert [e["kind"] for e in events].count("setpoint_cleared") == 1
    assert any(e["kind"] == "fault_cleared" and e["fault"] == "HEARTBEAT_LOST" for e in events)
    seqs = [e["seq"] for e in events]
    assert seqs == sorted(seqs)
