"""How the gateway is put together: one composition root, the command adapter, REST's fast
path and its yielding to the data path, and pacing on board time."""

from __future__ import annotations

import ast
import asyncio
import json
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from gateway_fakes import FakeBoard
from gateway_helpers import make_settings, serve, wait_for

from gateway import models as m
from gateway.api.fairness import MAX_WAIT_S, YieldToDataPath
from gateway.api.state import StateFastPath
from gateway.commands import CommandOutcome
from gateway.errors import SetpointLimitError
from gateway.runtime import build_gateway
from gateway.service import Gateway
from gateway.settings import GatewaySettings
from gateway.zenoh_bridge import CommandAdapter, ZenohBridge, _Every

GATEWAY = Path(__file__).resolve().parents[2] / "gateway"


def _imports(module: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(module.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_the_parts_import_no_service_and_the_service_builds_no_part() -> None:
    for part in ("zenoh_bridge", "pipeline", "views", "commands", "events", "transports"):
        assert "gateway.service" not in _imports(GATEWAY / f"{part}.py"), part
    service = (GATEWAY / "service.py").read_text()
    for constructor in ("Link(", "CommandSender(", "Pipeline(", "ZenohBridge(", "Recorder("):
        assert constructor not in service, constructor


def test_no_getattr_with_a_default_on_the_estimator_boundary() -> None:
    for name in ("service.py", "pipeline.py", "zenoh_bridge.py", "views.py"):
        for node in ast.walk(ast.parse((GATEWAY / name).read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "getattr":
                assert len(node.args) < 3, f"{name}:{node.lineno}: getattr with a default"


def test_the_root_wires_the_listeners_and_the_shorthand_does_the_same(tmp_path: Path) -> None:
    board = FakeBoard()
    gw = build_gateway(make_settings(tmp_path), source=(lambda: board, "fake", None))
    assert isinstance(gw.zenoh, ZenohBridge)
    assert gw.zenoh in gw.pipeline.listeners and gw.feedback_listener in gw.pipeline.listeners
    assert gw.zenoh.on_event in gw.events._sinks
    short = Gateway(make_settings(tmp_path), source=(lambda: board, "fake", None), zenoh=False)
    assert short.zenoh is None and short.pipeline.listeners == [short.feedback_listener]
    assert short.pipeline._on_status == short.on_status


class _Port:
    """A command port that records what it was asked and answers with futures it holds."""

    def __init__(self, refuse: bool = False) -> None:
        self.refuse = refuse
        self.futures: list[Future[CommandOutcome]] = []
        self.requests: list[Any] = []

    def _future(self) -> Future[CommandOutcome]:
        future: Future[CommandOutcome] = Future()
        self.futures.append(future)
        return future

    def submit_setpoint(
        self, request: m.SetpointRequest
    ) -> tuple[Future[CommandOutcome], m.Commanded]:
        if self.refuse:
            raise SetpointLimitError("pitch.angle_deg=80 is outside [-45, 45]")
        self.requests.append(request)
        return self._future(), None  # type: ignore[return-value]

    def submit_mode(self, request: m.ModeRequest) -> Future[CommandOutcome]:
        self.requests.append(request)
        return self._future()


def test_the_command_adapter_answers_every_command_once() -> None:
    port, results = _Port(), []
    adapter = CommandAdapter(port, results.append)
    adapter.setpoint(json.dumps({"mode": "neutral", "ttl_s": 2}).encode())
    adapter.mode(b'{"action": "arm"}')
    assert [type(r).__name__ for r in port.requests] == ["SetpointRequest", "ModeRequest"]
    assert results == []  # nothing until the board answers
    port.futures[0].set_result(CommandOutcome(command=None, attempts=2, ack=None, rtt_s=0.01))  # type: ignore[arg-type]
    port.futures[1].set_exception(TimeoutError("no ack"))
    assert [(r.ok, r.command, r.attempts) for r in results] == [
        (True, "setpoint", 2),
        (False, "arm", 0),
    ]
    adapter.setpoint(b'{"mode": "spin"}')
    adapter.mode(b"not json")
    CommandAdapter(_Port(refuse=True), results.append).setpoint(b'{"mode": "neutral"}')
    assert [r.ok for r in results[2:]] == [False, False, False]
    assert "outside" in (results[-1].detail or "")
    assert (adapter.received, adapter.invalid) == (4, 2)


def test_pacing_follows_board_time_and_survives_a_reboot() -> None:
    every = _Every(100.0)
    burst = [every.due(0.01 * k) for k in range(1, 11)]  # ten blocks read at once
    assert all(burst)
    assert not every.due(0.1005)  # the same block time again: not due
    assert every.due(0.002)  # board time started over: due at once, not in 0.1 s
    assert [every.due(0.002 + 0.005 * k) for k in range(1, 5)] == [False, True, False, True]
    rows = _Every(100.0)
    t = np.arange(1, 501) / 5000.0  # one late block: 100 ms of 5 kHz samples
    due = rows.due_rows(t)
    assert 10 <= len(due) <= 11 and np.all(np.diff(t[due])[:-1] >= 0.0075) and due[-1] == 499
    # a second of data in 10 ms blocks: 100 attitudes, one per block, the newest row
    blocks = (t[-1] + np.arange(1, 5001) / 5000.0).reshape(100, 50)
    assert [rows.due_rows(b) for b in blocks] == [[49]] * 100
    assert rows.due_rows(np.arange(1, 51) / 5000.0)[-1:] == [49]  # a reboot: at once


def _due_rows_searched(every: _Every, t: np.ndarray) -> list[int]:  # type: ignore[type-arg]
    """``_Every.due_rows`` by its searches alone (the usual block has a shortcut)."""
    if float(t[-1]) < every._next - 2.0 / every.hz:  # the clock went back, as due_rows does
        every._next = float(t[0])
    return every._searched(t)  # noqa: SLF001


def test_pacing_of_block_rows_takes_its_shortcut_only_where_the_search_agrees() -> None:
    """Blocks of random length, jitter, gaps and reboots: the rows and the pacing state are
    those of the plain search after every block."""
    rng = np.random.default_rng(7)
    fast, searched = _Every(100.0), _Every(100.0)
    t_last = 0.0
    for _ in range(3000):
        kind = rng.random()
        if kind < 0.01:
            t_last = 0.0  # the board rebooted
        elif kind < 0.03:
            t_last += rng.uniform(0.02, 0.5)  # a gap
        n = int(rng.choice([1, 2, 10, 50, 50, 50, 51, 100, 250, 500]))
        t = t_last + np.cumsum(rng.uniform(0.5, 1.5, n) / 5000.0)
        t_last = float(t[-1])
        assert fast.due_rows(t) == _due_rows_searched(searched, t)
        assert fast._next == searched._next


class _BusyGateway:
    def __init__(self, busy: bool) -> None:
        self.busy, self.calls = busy, 0

    def data_path_busy(self) -> bool:
        self.calls += 1
        return self.busy

    def state_json(self) -> bytes:
        return b'{"device":"x"}'


async def _never(scope: Any, receive: Any, send: Any) -> None:
    raise AssertionError("the fast path should have answered")


@pytest.mark.parametrize("busy", [False, True])
def test_rest_waits_for_a_busy_data_path_but_never_for_long(busy: bool) -> None:
    gateway = _BusyGateway(busy)
    app = YieldToDataPath(StateFastPath(_never, gateway=lambda: gateway), gateway=lambda: gateway)

    async def get() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            return await client.get("/state")

    loop = asyncio.new_event_loop()
    try:
        started = loop.time()
        r = loop.run_until_complete(get())
        waited = loop.time() - started
    finally:
        loop.close()
    assert r.status_code == 200 and r.json() == {"device": "x"}
    assert r.headers["content-length"] == str(len(r.content))
    assert app.waits == int(busy)
    if busy:
        assert gateway.calls >= 2 and waited >= MAX_WAIT_S  # it waited, then went ahead


def _factory(board: FakeBoard):  # type: ignore[no-untyped-def]
    def make(settings: GatewaySettings) -> Gateway:
        return build_gateway(settings, source=(lambda: board, "fake", None), zenoh=False)

    return make


def test_state_from_the_fast_path_is_the_state_model_as_json(tmp_path: Path) -> None:
    with serve(make_settings(tmp_path), _factory(FakeBoard())) as s:
        wait_for(lambda: s.client.get("/state").json()["attitude"] is not None, timeout=30)
        r = s.client.get("/state")
        assert r.status_code == 200 and r.headers["content-type"] == "application/json"
        state = m.State.model_validate_json(r.content)  # the documented schema's model
        assert state.device == s.gateway.device and state.servo is not None
        assert state.model_dump_json().encode() == r.content  # the model's JSON, byte for byte
        assert s.client.post("/state").status_code == 405  # only GET takes the fast path
