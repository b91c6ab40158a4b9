"""REST security with real uvicorn on loopback: the guard, the body cap, HTTPS, CORS, audit.

Oversized bodies are sent over a raw socket, so the test controls how much is ever written:
a 413 that comes back while most of the body was never sent proves it was not read.
"""

from __future__ import annotations

import socket
import ssl
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from gateway_fakes import FakeBoard
from gateway_helpers import make_settings, serve, wait_for

from gateway import audit
from gateway.security import make_lab_certificates
from gateway.service import Gateway
from gateway.settings import GatewaySettings
from protocol import Setpoint

TOKEN, READ_TOKEN = "ops-secret", "read-secret"


def _factory(board: FakeBoard):  # type: ignore[no-untyped-def]
    def make(settings: GatewaySettings) -> Gateway:
        return Gateway(settings, source=(lambda: board, "fake", None), zenoh=False)

    return make


@pytest.fixture
def records() -> Iterator[list[dict[str, Any]]]:
    got: list[dict[str, Any]] = []
    audit.add_sink(got.append)
    yield got
    audit.remove_sink(got.append)


def _raw_request(port: int, head: str, body: bytes = b"", *, chunked: bytes = b"") -> bytes:
    """Send ``head`` and ``body``; with ``chunked``, stream it until the server answers."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head.encode() + b"\r\n" + body)
        sent = 0
        if chunked:
            sock.setblocking(False)
            chunk = b"%x\r\n%s\r\n" % (len(chunked), chunked)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                try:
                    sock.sendall(chunk)
                    sent += len(chunked)
                except (BlockingIOError, BrokenPipeError, ConnectionResetError):
                    pass
                try:
                    first = sock.recv(65536)
                    if first:
                        sock.setblocking(True)
                        return first + _read_rest(sock) + f"\nSENT {sent}".encode()
                except BlockingIOError:
                    time.sleep(0.001)
            raise AssertionError("no answer while streaming")
        return _read_rest(sock)


def _read_rest(sock: socket.socket) -> bytes:
    out = b""
    sock.settimeout(10)
    while True:
        try:
            data = sock.recv(65536)
        except (ConnectionResetError, TimeoutError):
            return out
        if not data:
            return out
        out += data


def _head(method: str, path: str, port: int, *extra: str) -> str:
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", *extra, ""]
    return "\r\n".join(lines)


def test_bodies_are_capped_before_they_are_read(
    tmp_path: Path, records: list[dict[str, Any]]
) -> None:
    board = FakeBoard()
    settings = make_settings(tmp_path, http={"token": TOKEN})
    with serve(settings, _factory(board), token=TOKEN) as served:
        port = settings.http.port
        auth = f"Authorization: Bearer {TOKEN}"
        # 6 MB declared, 1 KiB sent: the 413 comes back at once.
        start = time.monotonic()
        answer = _raw_request(
            port,
            _head(
                "PUT",
                "/setpoint",
                port,
                auth,
                "Content-Type: application/json",
                "Content-Length: 6000000",
            ),
            b"{" + b" " * 1023,
        )
        took = time.monotonic() - start
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        assert b'"error":"too_large"' in answer.replace(b" ", b"")
        assert took < 5.0  # it never waited for the other 5.99 MB (never sent)
        # Chunked, no length: cut off at the limit while streaming, never 6 MB.
        answer = _raw_request(
            port,
            _head(
                "PUT",
                "/setpoint",
                port,
                auth,
                "Content-Type: application/json",
                "Transfer-Encoding: chunked",
            ),
            chunked=b" " * 16384,
        )
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        sent = int(answer.rsplit(b"SENT ", 1)[1])
        assert sent < 6_000_000
        # Without a token, a large body is refused before it is read (401, not 413).
        answer = _raw_request(
            port,
            _head(
                "PUT",
                "/setpoint",
                port,
                "Content-Type: application/json",
                "Content-Length: 4000000",
            ),
            b"{",
        )
        assert answer.startswith(b"HTTP/1.1 401"), answer[:200]
        # The gateway kept serving and nothing reached the board.
        assert served.client.get("/health").status_code in (200, 503)
        assert not [m for m in board.non_heartbeats() if isinstance(m, Setpoint)]
    results = [(r["command"], r["result"], r.get("status")) for r in records]
    assert ("setpoint", "too_large", 413) in results
    assert ("setpoint", "refused", 401) in results


def test_wrong_token_is_401_with_the_documented_body_and_counted(
    tmp_path: Path, records: list[dict[str, Any]]
) -> None:
    board = FakeBoard()
    settings = make_settings(
        tmp_path,
        http={"token": TOKEN},
        security={"read_token": READ_TOKEN},
        commands={"ack_timeout_s": 2.0},  # a loaded machine must not turn this into a 504
    )
    with serve(settings, _factory(board)) as served:
        c = served.client
        wait_for(lambda: c.get("/health").status_code == 200)
        for headers in (
            {},
            {"Authorization": "Bearer wrong"},
            {"Authorization": f"Bearer {READ_TOKEN}"},
        ):
            r = c.put("/setpoint", json={"mode": "neutral"}, headers=headers)
            assert r.status_code == 401
            assert r.json()["error"] == "unauthorized" and "token" in r.json()["detail"]
            assert r.headers["www-authenticate"] == "Bearer"
        # Reads need the read token (or the operator's); /health and the API pages stay open.
        assert c.get("/state").status_code == 401
        assert c.get("/state", headers={"Authorization": f"Bearer {READ_TOKEN}"}).status_code == 200
        assert c.get("/state", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert c.get("/openapi.json").status_code == 200
        ok = c.put(
            "/setpoint", json={"mode": "neutral"}, headers={"Authorization": f"Bearer {TOKEN}"}
        )
        assert ok.status_code == 200, ok.text
        stats = c.get("/stats", headers={"Authorization": f"Bearer {TOKEN}"}).json()
        assert stats["publishers"]["security"]["refused_rest"] == 3
    assert len([m for m in board.non_heartbeats() if isinstance(m, Setpoint)]) == 1
    setpoints = [r for r in records if r["command"] == "setpoint"]
    assert [r["result"] for r in setpoints] == ["refused", "refused", "refused", "ok"]
    assert setpoints[-1]["subject"] == "operator"
    assert setpoints[0]["subject"] == "anonymous@127.0.0.1"
    assert setpoints[2]["reason"] == "reader token"
    assert all(TOKEN not in str(r) and READ_TOKEN not in str(r) for r in records)


def test_https_with_generated_certificate_and_cors(tmp_path: Path) -> None:
    lab = tmp_path / "lab"
    make_lab_certificates(lab, {"gateway": []}, days=2)
    settings = make_settings(
        tmp_path,
        http={"token": TOKEN},
        security={
            "cert_file": str(lab / "gateway.pem"),
            "key_file": str(lab / "gateway.key"),
            "cors_origins": ["https://console.lab"],
        },
    )
    verify = ssl.create_default_context(cafile=str(lab / "ca.pem"))
    with serve(settings, _factory(FakeBoard()), token=TOKEN, verify=verify) as served:
        c = served.client
        assert str(c.base_url).startswith("https://")
        wait_for(lambda: c.get("/health").status_code == 200)
        preflight = c.options(
            "/setpoint",
            headers={
                "Origin": "https://console.lab",
                "Access-Control-Request-Method": "PUT",
                "Access-Control-Request-Headers": "authorization,content-type",
            },
        )
        assert preflight.headers["access-control-allow-origin"] == "https://console.lab"
        other = c.get("/health", headers={"Origin": "https://elsewhere.example"})
        assert "access-control-allow-origin" not in other.headers
        # A client that does not trust the lab CA cannot talk to it.
        with (
            pytest.raises(ssl.SSLError),
            socket.create_connection(("127.0.0.1", settings.http.port), timeout=5) as raw,
        ):
            ssl.create_default_context().wrap_socket(raw, server_hostname="localhost")


def test_cors_is_off_by_default(tmp_path: Path) -> None:
    with serve(make_settings(tmp_path), _factory(FakeBoard())) as served:
        r = served.client.options(
            "/setpoint",
            headers={"Origin": "https://console.lab", "Access-Control-Request-Method": "PUT"},
        )
        assert "access-control-allow-origin" not in r.headers
