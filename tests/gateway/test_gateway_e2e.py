"""End to end with real parts: a live simulated board on a real pty, read by pyserial; REST
through real uvicorn and httpx; attitude received by a separate client-mode Zenoh process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from gateway_helpers import Served, make_settings, serve, wait_for
from gateway_pty import PtyRelay

from protocol import Encoder, Telemetry, make_samples
from simulator.board import Board
from simulator.transports import PtyServer

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "e2e-token"
BASE_ROLL_DEG, BASE_PITCH_DEG = 3.0, -2.0
# Accuracy: the estimator states its 1-sigma; a correct filter is inside 3 sigma nearly always.
SIGMAS = 3.0
SETPOINT_TOLERANCE_DEG = 0.5
SETPOINT_TIME_S = 10.0


@pytest.fixture(scope="module")
def pty_board(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Served, Board]]:
    """A tilted, still base; the board behind simulator.PtyServer (`stabplat sim --pty`)."""
    board = Board(
        scenario="static", seed=7, base_roll_deg=BASE_ROLL_DEG, base_pitch_deg=BASE_PITCH_DEG
    )
    tmp = tmp_path_factory.mktemp("pty")
    with PtyServer(board) as server:
        settings = make_settings(
            tmp,
            device="ptysim",
            serial={"port": server.path},
            http={"token": TOKEN},
            estimator={"latitude_deg": 34.0},
        )
        with serve(settings, token=TOKEN) as served:
            wait_for(
                lambda: served.client.get("/health").json()["estimator_state"] == "running",
                timeout=30,
            )
            yield served, board


def test_serial_path_is_pyserial_on_the_pty(pty_board: tuple[Served, Board]) -> None:
    served, _ = pty_board
    # the link's identity, whatever else /health says: on a starved machine its frame rate
    # or latency may make it 503 for a moment, which is /health's job, not this test's
    health = served.client.get("/health").json()
    assert health["link_up"] is True, health
    assert health["link"].startswith("/dev/pts/"), health
    assert "SerialTransport" in repr(served.gateway.link._transport)  # noqa: SLF001


def test_separate_zenoh_client_receives_attitude_matching_truth(
    pty_board: tuple[Served, Board],
) -> None:
    served, board = pty_board
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "subscribe_attitude.py"),
            "--connect",
            served.zenoh_endpoint,
            "--key",
            "stabplat/ptysim/attitude",
            "--json",
            "--count",
            "20",
            "--timeout",
            "40",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    messages = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(messages) == 20, proc.stderr
    truth = np.degrees(board.truth()["euler_rad"])  # still base, disarmed: constant
    assert truth[0] == pytest.approx(BASE_ROLL_DEG, abs=0.01)
    for msg in messages:
        est, sigma = np.array(msg["euler_deg"]), np.array(msg["sigma_deg"])
        error = (est - truth + 180.0) % 360.0 - 180.0
        assert np.all(np.abs(error) <= SIGMAS * sigma), (est, truth, sigma)
        assert msg["estimator_state"] == "running"


def test_setpoint_moves_the_gimbal_and_state_shows_tracking(
    pty_board: tuple[Served, Board],
) -> None:
    served, board = pty_board
    c = served.client
    assert c.post("/mode", json={"action": "arm"}).status_code == 200
    target = {
        "mode": "angle",
        "roll": {"angle_deg": 0.0, "frame": "lock"},  # level the platform despite the base
        "pitch": {"angle_deg": 10.0, "frame": "follow"},  # 10° relative to the base
        "azimuth": {"angle_deg": 20.0, "frame": "follow"},
    }
    r = c.put("/setpoint", json=target)
    assert r.status_code == 200, r.text

    def on_target() -> dict[str, object] | None:
        state = c.get("/state").json()
        err = state["tracking_error_deg"]
        return state if err and max(abs(e) for e in err) < SETPOINT_TOLERANCE_DEG else None

    state = wait_for(on_target, timeout=SETPOINT_TIME_S)
    assert state["commanded"]["pitch"]["angle_deg"] == 10.0
    gimbal = np.degrees(board.truth()["gimbal_rad"])
    assert gimbal[1] == pytest.approx(10.0, abs=SETPOINT_TOLERANCE_DEG)
    assert gimbal[2] == pytest.approx(20.0, abs=SETPOINT_TOLERANCE_DEG)
    assert gimbal[0] == pytest.approx(-BASE_ROLL_DEG, abs=1.0)  # the roll gimbal cancels the base


def test_invalid_or_unauthorised_setpoint_moves_nothing(pty_board: tuple[Served, Board]) -> None:
    served, board = pty_board
    c = served.client
    before_cmd = c.get("/setpoint").json()
    r = c.put("/setpoint", json={"mode": "angle", "pitch": {"angle_deg": 60.0}})
    assert r.status_code == 422 and "outside" in r.json()["detail"]
    r = c.put(
        "/setpoint",
        json={"mode": "angle", "pitch": {"angle_deg": 5.0}},
        headers={"Authorization": ""},
    )
    assert r.status_code == 401
    time.sleep(1.0)
    after = np.degrees(board.truth()["gimbal_rad"])
    # still where the last accepted setpoint put it, not on the way to 60° or 5°
    assert after[1] == pytest.approx(10.0, abs=SETPOINT_TOLERANCE_DEG)
    assert after[2] == pytest.approx(20.0, abs=SETPOINT_TOLERANCE_DEG)
    assert c.get("/setpoint").json() == before_cmd


@pytest.fixture
def relay(tmp_path: Path) -> Iterator[PtyRelay]:
    board = Board(scenario="static", seed=11)
    with PtyRelay(board, tmp_path / "ttyBOARD") as r:
        yield r


def _relay_settings(tmp_path: Path, relay: PtyRelay):  # type: ignore[no-untyped-def]
    return make_settings(
        tmp_path,
        device="relay",
        serial={"port": str(relay.path), "reconnect_max_s": 0.5},
    )


def test_pty_closed_and_reopened_reports_down_then_recovers(
    tmp_path: Path, relay: PtyRelay
) -> None:
    with serve(_relay_settings(tmp_path, relay)) as served:
        c = served.client
        wait_for(lambda: c.get("/health").status_code == 200, timeout=20)
        lost_before = c.get("/stats").json()["decoder"]["frames_lost"]
        relay.unplug()
        down = wait_for(lambda: (h := c.get("/health")).status_code == 503 and h.json(), timeout=10)
        assert down["link_up"] is False and any("link down" in r for r in down["reasons"])
        time.sleep(1.0)  # the board keeps sending into the void: about 500 frames
        relay.replug()
        up = wait_for(lambda: (h := c.get("/health")).status_code == 200 and h.json(), timeout=10)
        assert up["link_up"] is True
        stats = c.get("/stats").json()
        assert stats["link"]["disconnects"] >= 1 and stats["link"]["connects"] >= 2
        # A reopened link starts the sequence history afresh (docs/protocol.md §4): the frames
        # sent into the void are not counted as lost, nor is the jump in seq.
        assert stats["decoder"]["frames_lost"] - lost_before <= 5


def test_garbage_bytes_are_counted_not_fatal(tmp_path: Path, relay: PtyRelay) -> None:
    rng = np.random.default_rng(5)
    with serve(_relay_settings(tmp_path, relay)) as served:
        c = served.client
        wait_for(lambda: c.get("/health").status_code == 200, timeout=20)
        samples = make_samples(10)
        samples["ticks"] = 200 * np.arange(10)  # a batch needs a tick period (§7.1)
        frame = bytearray(Encoder().encode(Telemetry(samples=samples)))
        frame[len(frame) // 2] ^= 0xFF  # a well-framed telemetry frame with a bad CRC
        for _ in range(20):
            relay.inject(bytes(frame))
            relay.inject(rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
            time.sleep(0.01)
        stats = wait_for(lambda: (s := c.get("/stats").json())["decoder"]["crc_errors"] > 0 and s)
        assert stats["decoder"]["bytes_skipped"] > 0
        assert stats["pipeline"]["estimator_errors"] == 0
        frames = stats["decoder"]["frames_ok"]
        wait_for(lambda: c.get("/stats").json()["decoder"]["frames_ok"] > frames + 100)
        wait_for(lambda: c.get("/health").status_code == 200, timeout=10)


def test_board_limits_narrow_the_configured_ones(tmp_path: Path) -> None:
    wide = {"min_deg": -60.0, "max_deg": 60.0, "max_rate_dps": 400.0}
    settings = make_settings(tmp_path, limits={"roll": wide})  # built-in simulator
    with serve(settings) as served:
        c = served.client

        def roll_caps() -> dict[str, float] | None:
            axes = c.get("/capabilities").json()["axes"]
            return axes[0] if axes[0]["max_deg"] < 60 else None

        roll = wait_for(roll_caps, timeout=20)  # after the board's PARAM_REPORTs
        assert roll["max_deg"] == pytest.approx(45.0, abs=1e-3)  # the board's ANGLE_LIMIT_ROLL
        assert roll["max_rate_dps"] == pytest.approx(np.degrees(3.0), abs=1e-2)
        r = c.put("/setpoint", json={"mode": "angle", "roll": {"angle_deg": 50.0}})
        assert r.status_code == 422 and "roll.angle_deg=50" in r.text


def test_any_pyserial_url_works_socket(tmp_path: Path) -> None:
    from simulator.transports import TcpServer

    board = Board(scenario="static", seed=2)
    with TcpServer(board) as server:
        url = f"socket://127.0.0.1:{server.port}"
        with serve(make_settings(tmp_path, serial={"port": url})) as served:
            c = served.client
            health = wait_for(lambda: (h := c.get("/health")).status_code == 200 and h.json())
            assert health["link"] == url
            assert c.post("/mode", json={"action": "arm"}).status_code == 200  # both directions
            time.sleep(1.0)
            stats = c.get("/stats").json()
            # reading keeps up: no acks lost behind a backlog, no frames lost
            assert stats["commands"]["heartbeat_acks"] >= stats["commands"]["heartbeats"] - 3
            assert stats["decoder"]["frames_lost"] <= 5


def test_rest_example_points_the_simulated_platform(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, http={"token": TOKEN})
    with serve(settings, token=TOKEN) as served:
        wait_for(lambda: served.client.get("/health").status_code == 200, timeout=20)
        url = f"http://127.0.0.1:{settings.http.port}"
        proc = subprocess.run(
            [sys.executable, str(ROOT / "examples" / "point_platform.py"), "--url", url,
             "--token", TOKEN, "--pitch", "5", "--follow-all", "--seconds", "1"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert "tracking error" in proc.stdout
        assert served.client.get("/setpoint").json()["pitch"]["angle_deg"] == 5.0


def test_the_rest_example_waits_for_a_gateway_that_is_not_up_yet(tmp_path: Path) -> None:
    # `make run` then at once `make point`: the example waits (saying for what) instead of
    # failing on a refused connection or a 503 "starting"
    settings = make_settings(tmp_path, http={"token": TOKEN})
    url = f"http://127.0.0.1:{settings.http.port}"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "examples" / "point_platform.py"), "--url", url,
         "--token", TOKEN, "--pitch", "5", "--seconds", "1", "--wait", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(1.5)  # the example is already waiting when the gateway starts
        with serve(settings, token=TOKEN, wait_for_gateway=False) as served:
            out, err = proc.communicate(timeout=60)
            assert proc.returncode == 0, err
            assert "waiting for the gateway" in err
            assert "tracking error" in out
            assert served.client.get("/setpoint").json()["pitch"]["angle_deg"] == 5.0
    finally:
        proc.kill()


def test_drift_estimate_goes_back_to_the_board_when_enabled(tmp_path: Path) -> None:
    from gateway.feedback import FeedbackGate
    from gateway.service import Gateway

    settings = make_settings(
        tmp_path, commands={"send_drift_correction": True}, publish={"drift_hz": 5.0}
    )
    with Gateway(settings, zenoh=False) as gw:
        # a wide drift gate, so that the estimate is trusted within seconds (the default,
        # 0.01 °/s, takes the better part of a minute)
        gw.feedback_gate = FeedbackGate(max_drift_sigma_dps=0.05)
        board = gw.sim_board
        assert board is not None
        wait_for(lambda: board.references_applied > 0, timeout=20)  # on by default
        wait_for(lambda: np.any(board.engine.drift_correction != 0.0), timeout=20)
        sent = np.array(board.engine.drift_correction)
        estimate = np.array(gw.drift().drift_dps) if gw.drift() else None
        assert estimate is not None
        # Each axis goes once its own σ is trusted (docs/gateway.md, "Pointing feedback"); an
        # axis not yet trusted is still 0 on the board. What was sent is the estimate, rad/s.
        axes = sent != 0.0
        assert np.allclose(np.degrees(sent[axes]), estimate[axes], atol=0.05)
        assert gw.stats().publishers["drift-correction"]["errors"] == 0
