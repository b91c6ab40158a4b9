"""Zenoh security with real sessions on loopback: user/password, mutual TLS, access control.

The gateway is the router (clients connect to it, as with ``stabplat run``); a second test runs
the router configuration ``stabplat zenoh-router-config`` writes, in a router session of its
own, with the gateway connecting to it as a client (the compose.secure.yaml topology).
Certificates are made by the test (``gateway.security.make_lab_certificates``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from gateway_fakes import FakeBoard
from gateway_helpers import free_port, make_settings, wait_for

from gateway.security import make_lab_certificates, router_config
from gateway.service import Gateway
from protocol import Setpoint

ROOT = Path(__file__).resolve().parents[2]
DEVICE = "bench1"
PREFIX = f"stabplat/{DEVICE}"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    lab = tmp_path_factory.mktemp("lab")
    names: dict[str, list[str]] = {n: [] for n in ("gateway", "operator", "reader", "router")}
    names["visitor"] = []  # signed by the lab CA, but in no role
    make_lab_certificates(lab, names, days=2)
    other = tmp_path_factory.mktemp("other")
    make_lab_certificates(other, {"operator": []}, days=2)  # same name, another CA
    return {"lab": lab, "other": other}


def _client(
    endpoint: str,
    *,
    user: str | None = None,
    password: str | None = None,
    tls: dict[str, str] | None = None,
) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
        )
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(config)


def _tls(pki: Path, name: str | None, ca: Path | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"root_ca_certificate": str(ca or pki / "ca.pem")}
    if name is not None:
        out.update(
            connect_certificate=str(pki / f"{name}.pem"),
            connect_private_key=str(pki / f"{name}.key"),
            enable_mtls=True,
        )
    return out


@pytest.fixture
def token_gateway(tmp_path: Path) -> Iterator[Gateway]:
    settings = make_settings(
        tmp_path,
        device=DEVICE,
        http={"token": "ops-secret"},
        security={"mode": "token", "read_token": "read-secret"},
        publish={"attitude_hz": 50},
    )
    board = FakeBoard()
    with Gateway(settings, source=(lambda: board, "fake", None)) as gw:
        gw.test_board = board  # type: ignore[attr-defined]
        yield gw


def _setpoints(board: FakeBoard) -> list[Setpoint]:
    return [m for m in board.non_heartbeats() if isinstance(m, Setpoint)]


def _drain(sub: Any, seconds: float) -> list[bytes]:
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
        else:
            out.append(sample.payload.to_bytes())
    return out


def _setpoint_json(pitch: float) -> str:
    return json.dumps({"mode": "angle", "pitch": {"angle_deg": pitch}})


def test_token_mode_only_an_operator_commands_and_only_the_gateway_publishes(
    token_gateway: Gateway,
) -> None:
    endpoint = token_gateway.settings.zenoh.listen[0]
    board: FakeBoard = token_gateway.test_board  # type: ignore[attr-defined]
    # No credentials, or a wrong password: the session cannot even open.
    with pytest.raises(zenoh.ZError):
        _client(endpoint)
    with pytest.raises(zenoh.ZError):
        _client(endpoint, user="operator", password="guess")
    with (
        _client(endpoint, user="reader", password="read-secret") as reader,
        _client(endpoint, user="reader", password="read-secret") as watcher,
        _client(endpoint, user="operator", password="ops-secret") as operator,
        watcher.declare_subscriber(f"{PREFIX}/cmd/result") as results,
        watcher.declare_subscriber(f"{PREFIX}/attitude") as attitude,
    ):
        time.sleep(0.5)  # let the subscriptions propagate
        # A reader's setpoint is dropped by the gateway's access control: nothing is sent.
        reader.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(7))
        # Fake attitude from a reader and from an operator: neither reaches another subscriber.
        for session in (reader, operator):
            session.put(f"{PREFIX}/attitude", json.dumps({"device": "FAKE"}))
        # An operator may not fake a command result either.
        operator.put(f"{PREFIX}/cmd/result", json.dumps({"ok": True, "command": "FAKE"}))
        seen = _drain(attitude, 1.5)
        assert seen and all(json.loads(p)["device"] == DEVICE for p in seen)
        assert _drain(results, 0.1) == []
        assert _setpoints(board) == []
        assert token_gateway.stats().publishers["zenoh/inbound"]["commands"] == 0
        # The operator's setpoint is acknowledged and reaches the board.
        operator.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(5))
        accepted = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert accepted["ok"] is True and accepted["command"] == "setpoint"
        # A reader reads the state queryable.
        replies = list(reader.get(f"{PREFIX}/state", timeout=5))
        assert replies and replies[0].ok is not None
    assert len(_setpoints(board)) == 1
    assert token_gateway.commanded is not None and token_gateway.commanded.pitch.angle_deg == 5


def test_tls_mode_mutual_tls_and_access_control(tmp_path: Path, pki: dict[str, Path]) -> None:
    lab = pki["lab"]
    endpoint = f"tls/localhost:{free_port()}"
    settings = make_settings(
        tmp_path,
        device=DEVICE,
        zenoh={"listen": [endpoint]},
        http={"token": "ops-secret"},
        security={
            "mode": "tls",
            "ca_file": str(lab / "ca.pem"),
            "cert_file": str(lab / "gateway.pem"),
            "key_file": str(lab / "gateway.key"),
        },
        publish={"attitude_hz": 50},
    )
    board = FakeBoard()
    with Gateway(settings, source=(lambda: board, "fake", None)) as gw:
        # No client certificate, or one from another CA (with the operator's very name): refused.
        with pytest.raises(zenoh.ZError):
            _client(endpoint, tls=_tls(lab, None))
        with pytest.raises(zenoh.ZError):
            _client(endpoint, tls=_tls(pki["other"], "operator", ca=lab / "ca.pem"))
        with (
            _client(endpoint, tls=_tls(lab, "reader")) as reader,
            _client(endpoint, tls=_tls(lab, "operator")) as operator,
            _client(endpoint, tls=_tls(lab, "visitor")) as visitor,  # our CA, but no role
            reader.declare_subscriber(f"{PREFIX}/cmd/result") as results,
            reader.declare_subscriber(f"{PREFIX}/attitude") as attitude,
        ):
            time.sleep(0.5)
            subjects = sorted(link.auth_identifier or "" for link in gw.zenoh._session.info.links())
            assert subjects == ["operator", "reader", "visitor"]
            # A subject with no role is refused (counted, logged once) as it connects ...
            wait_for(lambda: gw.refusals.counters().get("refused_zenoh") == 1)
            visitor.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(6))  # ... and can do nothing
            reader.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(7))
            operator.put(f"{PREFIX}/attitude", json.dumps({"device": "FAKE"}))
            seen = _drain(attitude, 1.5)
            assert seen and all(json.loads(p)["device"] == DEVICE for p in seen)
            assert _setpoints(board) == []
            operator.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(4))
            accepted = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
            assert accepted["ok"] is True
        assert len(_setpoints(board)) == 1
        # The example subscriber authenticates with the reader's certificate (as in compose).
        proc = subprocess.run(
            [
                sys.executable,
                str(ROOT / "examples" / "subscribe_attitude.py"),
                *("--connect", endpoint, "--json", "--count", "3", "--timeout", "30"),
                *("--ca", str(lab / "ca.pem")),
                *("--cert", str(lab / "reader.pem"), "--private-key", str(lab / "reader.key")),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        lines = [json.loads(line) for line in proc.stdout.splitlines()]
        assert len(lines) == 3 and all(m["device"] == DEVICE for m in lines), proc.stderr


def test_generated_router_config_enforces_the_rules_for_a_client_gateway(
    tmp_path: Path, pki: dict[str, Path]
) -> None:
    """compose.secure.yaml's topology: a router of its own, the gateway one of its clients."""
    lab = pki["lab"]
    router_endpoint = f"tls/localhost:{free_port()}"
    settings = make_settings(
        tmp_path,
        device=DEVICE,
        zenoh={"mode": "client", "listen": [], "connect": [router_endpoint]},
        http={"token": "ops-secret"},
        security={
            "mode": "tls",
            "ca_file": str(lab / "ca.pem"),
            "cert_file": str(lab / "gateway.pem"),
            "key_file": str(lab / "gateway.key"),
        },
        publish={"attitude_hz": 50},
    )
    config = zenoh.Config.from_json5(
        json.dumps(
            router_config(
                settings,
                listen=[router_endpoint],
                ca_file=str(lab / "ca.pem"),
                cert_file=str(lab / "router.pem"),
                key_file=str(lab / "router.key"),
            )
        )
    )
    board = FakeBoard()
    with (
        zenoh.open(config),
        Gateway(settings, source=(lambda: board, "fake", None)),
        _client(router_endpoint, tls=_tls(lab, "reader")) as reader,
        _client(router_endpoint, tls=_tls(lab, "operator")) as operator,
        reader.declare_subscriber(f"{PREFIX}/attitude") as attitude,
        reader.declare_subscriber(f"{PREFIX}/cmd/result") as results,
    ):
        time.sleep(0.5)
        reader.put(f"{PREFIX}/attitude", json.dumps({"device": "FAKE"}))  # via the router
        operator.put(f"{PREFIX}/attitude", json.dumps({"device": "FAKE"}))
        reader.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(7))
        with (
            _client(router_endpoint, tls=_tls(lab, "reader")) as other_reader,
            other_reader.declare_subscriber(f"{PREFIX}/attitude") as other,
        ):
            seen = _drain(other, 1.5)
        assert seen and all(json.loads(p)["device"] == DEVICE for p in seen)
        assert _setpoints(board) == []
        operator.put(f"{PREFIX}/cmd/setpoint", _setpoint_json(3))
        accepted = json.loads(wait_for(results.try_recv, timeout=10).payload.to_bytes())
        assert accepted["ok"] is True
        assert _drain(attitude, 0.2)  # the reader still gets the real attitude
    assert len(_setpoints(board)) == 1


def test_stabplat_run_in_tls_mode_serves_https_and_mutual_tls(
    tmp_path: Path, pki: dict[str, Path]
) -> None:
    """The command users run: flags to settings, HTTPS and mutual-TLS Zenoh on the simulator."""
    import signal
    import ssl

    import httpx

    lab = pki["lab"]
    http, zport = free_port(), free_port()
    endpoint = f"tls/localhost:{zport}"
    (tmp_path / "s.toml").write_text("")  # an explicit --config must exist
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "run", "--config", str(tmp_path / "s.toml"),
         "--device", DEVICE, "--http", f"127.0.0.1:{http}", "--zenoh-listen", endpoint,
         "--security", "tls", "--token", "ops-secret", "--ca", str(lab / "ca.pem"),
         "--cert", str(lab / "gateway.pem"), "--key", str(lab / "gateway.key")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    verify = ssl.create_default_context(cafile=str(lab / "ca.pem"))
    try:
        with httpx.Client(base_url=f"https://127.0.0.1:{http}", verify=verify, timeout=5) as c:

            def answers() -> bool:  # and the gateway runs (REST answers while it starts)
                try:
                    reasons = c.get("/health").json().get("reasons", [])
                except httpx.HTTPError:
                    return proc.poll() is not None  # stop waiting if it died
                return not any(r.startswith("starting") for r in reasons)

            wait_for(answers, timeout=90, interval=0.2)
            assert proc.poll() is None
            refused = c.put("/setpoint", json={"mode": "neutral"})
            assert refused.status_code == 401 and refused.json()["error"] == "unauthorized"
            with (
                _client(endpoint, tls=_tls(lab, "reader")) as reader,
                reader.declare_subscriber(f"{PREFIX}/attitude") as attitude,
            ):
                sample = wait_for(attitude.try_recv, timeout=30)
                assert json.loads(sample.payload.to_bytes())["device"] == DEVICE
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert f"REST on https://127.0.0.1:{http}" in out, out
    assert "security tls: operators operator, readers reader, gateway gateway" in out
    assert "Traceback" not in out
