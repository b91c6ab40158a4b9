"""Helpers for the gateway tests: free loopback ports, a gateway served by real uvicorn.

Everything binds 127.0.0.1 on ports picked free, so the suite never collides with a running
``make run`` (7447/8000).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import uvicorn

from gateway.api import create_app
from gateway.service import Gateway
from gateway.settings import GatewaySettings, load_settings


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Served:
    gateway: Gateway
    client: httpx.Client
    settings: GatewaySettings
    zenoh_endpoint: str


@contextmanager
def serve(
    settings: GatewaySettings,
    gateway_factory: Callable[[GatewaySettings], Gateway] = Gateway,
    token: str | None = None,
    verify: Any = True,
    *,
    wait_for_gateway: bool = True,
) -> Iterator[Served]:
    """Run the app under real uvicorn on a free port; yield an httpx client for it, once the
    gateway runs (or, ``wait_for_gateway=False``, as soon as REST is up).

    With a certificate in ``settings.security`` it serves HTTPS (as ``stabplat run`` does);
    ``verify`` is then the client's ``ssl.SSLContext``.
    """
    from gateway.security import uvicorn_tls

    app = create_app(settings, gateway_factory)
    tls = uvicorn_tls(settings)
    config = uvicorn.Config(
        app,
        host="127.0.0.1",
        port=settings.http.port,
        log_level="warning",
        lifespan="on",
        **tls,
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60  # the lifespan warms the kernels: slow on a loaded host
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    # The gateway is built on a starter thread (gateway.runtime): wait until it runs.
    startup = app.state.startup
    while wait_for_gateway and (startup is None or startup.wait(timeout=0.05) is None):
        if startup is not None and startup.error is not None:
            server.should_exit = True
            raise RuntimeError(f"the gateway did not start: {startup.error}")
        if not thread.is_alive() or time.monotonic() > deadline + 60:
            raise RuntimeError("the gateway did not start")
        startup = app.state.startup
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        scheme = "https" if tls else "http"
        with httpx.Client(
            base_url=f"{scheme}://127.0.0.1:{settings.http.port}",
            headers=headers,
            timeout=10,
            verify=verify,
        ) as client:
            yield Served(app.state.gateway, client, settings, settings.zenoh.listen[0])
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        if thread.is_alive():
            raise RuntimeError("the gateway did not shut down within 30 s")


def make_settings(tmp_path: Path, **overrides: Any) -> GatewaySettings:
    """Settings on free ports, a config file in tmp_path, no environment leaking in."""
    port = free_port()
    zport = free_port()
    cli: dict[str, Any] = {
        "config_file": str(tmp_path / "stabplat.toml"),
        "http": {"host": "127.0.0.1", "port": port},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{zport}"]},
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(cli.get(key), dict):
            cli[key] = {**cli[key], **value}
        else:
            cli[key] = value
    return load_settings(cli)


def wait_for(predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.05) -> Any:
    """Poll until ``predicate()`` is truthy; return its value or fail with the last one."""
    deadline = time.monotonic() + timeout
    value = predicate()
    while not value:
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s (last: {value!r})")
        time.sleep(interval)
        value = predicate()
    return value
