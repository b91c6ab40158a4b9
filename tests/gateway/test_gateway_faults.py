"""Bad input and a failing estimator, against the real app (uvicorn, httpx) and real Zenoh.

Each case was once a crash, a hang or a plain-text 500: a ttl the wire cannot carry killed the
command sender; NaN in a body made FastAPI's own 422 handler fail; an absurd calibration made
every ``GET /state`` a 500 while ``/health`` said all was well.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import zenoh
from gateway_fakes import FakeBoard
from gateway_helpers import Served, make_settings, serve, wait_for

from gateway.models import WIRE_MAX_TTL_S
from gateway.service import Gateway
from gateway.settings import GatewaySettings
from protocol import Setpoint
from protocol.messages import Heartbeat


def _factory(board: FakeBoard, zenoh_on: bool = False):  # type: ignore[no-untyped-def]
    def make(settings: GatewaySettings) -> Gateway:
        return Gateway(settings, source=(lambda: board, "fake", None), zenoh=zenoh_on)

    return make


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Served, FakeBoard]]:
    board = FakeBoard()
    settings = make_settings(tmp_path_factory.mktemp("faults"), commands={"ack_timeout_s": 2.0})
    with serve(settings, _factory(board)) as s:
        wait_for(lambda: s.client.get("/health").status_code == 200, timeout=30)
        yield s, board


def _beats(board: FakeBoard) -> int:
    return sum(isinstance(m, Heartbeat) for m in board.commands)


def _setpoints(board: FakeBoard) -> list[Setpoint]:
    return [m for m in board.non_heartbeats() if isinstance(m, Setpoint)]


def test_a_ttl_beyond_the_wire_is_422_and_the_sender_keeps_going(
    served: tuple[Served, FakeBoard],
) -> None:
    s, board = served
    c = s.client
    before = len(_setpoints(board))
    r = c.put("/setpoint", json={"mode": "neutral", "ttl_s": 66})
    assert r.status_code == 422, r.text
    assert r.json()["error"] == "invalid"
    assert ["body", "ttl_s"] in [e["loc"] for e in r.json()["detail"]]
    r = c.put("/setpoint", json={"mode": "rate", "azimuth": {"rate_dps": 1e6}})
    assert r.status_code == 422 and "rate_dps" in r.text  # beyond the i32 of µrad/s
    assert len(_setpoints(board)) == before  # nothing was sent
    r = c.put("/setpoint", json={"mode": "neutral", "ttl_s": WIRE_MAX_TTL_S})
    assert r.status_code == 200, r.text  # the longest the wire carries goes through
    assert _setpoints(board)[-1].ttl_ms == 0xFFFF
    beats = _beats(board)
    wait_for(lambda: _beats(board) >= beats + 3, timeout=5)  # still beating
    assert c.get("/capabilities").json()["max_ttl_s"] == WIRE_MAX_TTL_S
    assert c.get("/health").status_code == 200


_NON_FINITE = [
    ("/setpoint", '{"mode": "angle", "roll": {"angle_deg": NaN}}', "angle_deg"),
    ("/setpoint", '{"mode": "angle", "pitch": {"angle_deg": Infinity}}', "angle_deg"),
    ("/setpoint", '{"mode": "rate", "azimuth": {"rate_dps": -Infinity}}', "rate_dps"),
    ("/setpoint", '{"mode": "angle", "roll": {"angle_deg": 1e309}}', "angle_deg"),
    ("/setpoint", '{"mode": "neutral", "ttl_s": NaN}', "ttl_s"),
    ("/setpoint", '{"mode": NaN}', "mode"),
    ("/mode", '{"action": NaN}', "action"),
    ("/mode", '{"action": 1e309}', "action"),
]


def test_nan_infinity_and_overflow_are_a_json_422_naming_the_field(
    served: tuple[Served, FakeBoard],
) -> None:
    s, board = served
    before = len(_setpoints(board))
    for path, body, field in _NON_FINITE:
        method = s.client.put if path == "/setpoint" else s.client.post
        r = method(path, content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 422, (body, r.status_code, r.text)
        answer = r.json()  # valid JSON, not a plain-text 500
        assert answer["error"] == "invalid"
        assert any(field in e["loc"] for e in answer["detail"]), (body, answer)
        assert "NaN" not in r.text and "Infinity" not in r.text  # the input is not echoed
    assert len(_setpoints(board)) == before


def test_a_422_never_echoes_the_input(served: tuple[Served, FakeBoard]) -> None:
    s, _ = served
    # Under the body cap (security.max_body_bytes, 64 KiB), so the validator sees it whole.
    body = {"mode": "x" * 40_000, "k" * 20_000: 1}
    r = s.client.put("/setpoint", json=body)
    assert r.status_code == 422
    assert len(r.content) < 4000, len(r.content)
    assert {"mode", "k" * 63 + "…"} <= {e["loc"][-1] for e in r.json()["detail"]}


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"calibration": {"gyro": {"scale": [1e300, 1e300, 1e300]}}}, "calibration.gyro.scale"),
        ({"calibration": {"acc": {"bias": [1e308] * 6}}}, "calibration.acc.bias"),
        ({"calibration": {"encoder": {"offset": [0, 0, 1e20]}}}, "calibration.encoder.offset"),
        ({"geometry": {"lever_arm_m": [0.1, 0.1, 1e300]}}, "lever_arm_m"),
        ({"limits": {"azimuth": {"min_deg": -1e12, "max_deg": 1e12}}}, "min_deg"),
    ],
)
def test_an_implausible_calibration_or_limit_is_422_naming_the_field(
    served: tuple[Served, FakeBoard], patch: dict[str, Any], field: str
) -> None:
    s, _ = served
    before = s.client.get("/config").json()
    r = s.client.patch("/config", json=patch)
    assert r.status_code == 422, r.text
    assert field in r.json()["detail"]
    assert s.client.get("/config").json() == before
    assert s.client.get("/state").status_code == 200


class _NaNEstimator:
    """Whatever a broken calibration makes of the estimator's arithmetic: NaN everywhere."""

    state = "running"
    drift_sigma = np.full(3, np.nan)
    gyro_scale_misalignment = gyro_scale_sigma = np.full((3, 3), np.nan)

    def update(self, t: Any, gyro: Any, acc: Any) -> Any:
        n = len(t)
        nan = np.full((n, 3), np.nan)
        return SimpleNamespace(
            t=t, q=np.full((n, 4), np.nan), euler_deg=nan, sigma_deg=nan, rate=nan, drift=nan
        )


class _RaisingEstimator:
    state = "running"
    drift_sigma = np.full(3, np.nan)
    gyro_scale_misalignment = gyro_scale_sigma = np.full((3, 3), np.nan)

    def update(self, t: Any, gyro: Any, acc: Any) -> Any:
        raise np.linalg.LinAlgError("SVD did not converge")


@pytest.mark.parametrize("broken", [_NaNEstimator, _RaisingEstimator])
def test_a_failing_estimator_never_makes_state_500_and_health_says_so(
    tmp_path: Path, broken: type
) -> None:
    board = FakeBoard()
    with serve(make_settings(tmp_path), _factory(board)) as s:
        c = s.client
        wait_for(lambda: c.get("/state").json()["attitude"] is not None, timeout=30)
        gw = s.gateway
        gw.pipeline.reconfigure(gw.calibration, lambda rate_hz: broken())

        def failing() -> Any:
            r = c.get("/health")
            reasons = r.json()["reasons"]
            return r.status_code == 503 and any("estimator failing" in x for x in reasons)

        wait_for(failing, timeout=10)
        for _ in range(5):
            r = c.get("/state")
            assert r.status_code == 200, r.text
            if broken is _NaNEstimator:
                assert r.json()["attitude"] is None and r.json()["drift"] is None
            time.sleep(0.05)
        assert c.get("/state").json()["servo"] is not None  # the rest of the state still there


def _client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def test_zenoh_setpoints_get_the_same_wire_ranges(tmp_path: Path) -> None:
    board = FakeBoard()
    settings = make_settings(tmp_path, device="faults1", commands={"ack_timeout_s": 2.0})
    with (
        Gateway(settings, source=(lambda: board, "fake", None)) as gw,
        _client(settings.zenoh.listen[0]) as session,
        session.declare_subscriber("stabplat/faults1/cmd/result") as results,
    ):
        time.sleep(0.5)  # let the subscription propagate
        pub = session.declare_publisher(
            "stabplat/faults1/cmd/setpoint", congestion_control=zenoh.CongestionControl.BLOCK
        )
        pub.put(json.dumps({"mode": "neutral", "ttl_s": 66}))
        refused = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert refused["ok"] is False and "ttl_s" in refused["detail"]
        pub.put(b'{"mode": "angle", "roll": {"angle_deg": NaN}}')
        refused = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert refused["ok"] is False and "angle_deg" in refused["detail"]
        pub.put(json.dumps({"mode": "neutral", "ttl_s": 65}))
        accepted = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert accepted["ok"] is True, accepted
        pub.undeclare()
        assert gw.sender.counters.sender_errors == 0
    assert {m.ttl_ms for m in _setpoints(board)} == {65_000}  # (a resend on a slow machine)
