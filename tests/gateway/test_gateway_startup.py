"""The start-up order of `stabplat run` (gateway.runtime.Startup): the gateway is started before
the REST side is built, and the app then serves that same start-up."""

from __future__ import annotations

import time
from pathlib import Path

from fastapi.testclient import TestClient
from gateway_fakes import FakeBoard
from gateway_helpers import make_settings, wait_for

from gateway.api import create_app
from gateway.runtime import Startup
from gateway.service import Gateway
from gateway.settings import GatewaySettings


def _fake_gateway(settings: GatewaySettings) -> Gateway:
    board = FakeBoard()
    return Gateway(settings, source=(lambda: board, "fake", None), zenoh=False)


def test_a_gateway_started_before_the_app_is_the_one_it_serves(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    startup = Startup(settings, _fake_gateway)
    startup.start()
    gateway = startup.wait(120)  # running before the app exists (as `stabplat run` starts it)
    assert gateway is not None
    app = create_app(settings, startup=startup)
    with TestClient(app) as client:  # runs the lifespan: publishes the running gateway
        assert app.state.gateway is gateway and app.state.startup is startup
        wait_for(lambda: client.get("/health").status_code == 200, timeout=30)
        wait_for(lambda: client.get("/state").json()["attitude"] is not None, timeout=30)
    assert startup.gateway is None  # leaving the lifespan stopped it


def test_a_build_that_failed_before_the_app_existed_is_reported_to_it(tmp_path: Path) -> None:
    def broken(settings: GatewaySettings) -> Gateway:
        raise RuntimeError("no such board")

    startup = Startup(make_settings(tmp_path), broken)
    startup.start()
    assert not startup.wait_running(30)
    heard: list[BaseException] = []
    startup.notify(on_failed=heard.append)  # what the app's lifespan does, later
    assert [str(e) for e in heard] == ["no such board"]
    assert startup.phase == "failed to start: no such board"


def test_waiting_for_the_gateway_is_bounded(tmp_path: Path) -> None:
    def slow(settings: GatewaySettings) -> Gateway:
        time.sleep(3)
        return _fake_gateway(settings)

    startup = Startup(make_settings(tmp_path), slow)
    with startup:
        began = time.monotonic()
        assert not startup.wait_running(0.3)  # REST does not wait for it past the bound
        assert time.monotonic() - began < 2.5
        assert startup.wait(30) is not None
