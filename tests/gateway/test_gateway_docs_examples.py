"""Every JSON request example in docs/*.md does what it appears to do, on a real gateway.

The examples are found wherever a reader meets them: ```json blocks, inline code spans
(``PATCH /config {...}``, ``{"action": "arm" | "disarm"}`` with its alternatives) and the
``json.dumps({...})`` of Python examples. Each one is a setpoint, a mode action or a config
patch by its shape; it is sent to the gateway (real uvicorn, real httpx, the in-process
simulated board behind real encoded bytes) and must be accepted, and every field it sets must
show: a setpoint's axis fields in the board's own target, lock flag and mode (and in
``/state``'s ``commanded``), an action in the board's mode and faults, a config value in
``GET /config`` and in the settings the gateway runs on. A field that the board ignores in the
example's mode (``rate_dps`` in angle mode) fails the test.
"""

from __future__ import annotations

import ast
import contextlib
import itertools
import json
import math
import re
from pathlib import Path
from typing import Any

import pytest
from gateway_helpers import make_settings, serve, wait_for

import estimator.api  # noqa: F401  (scipy via filterpy: imported before serve's start deadline)
from gateway.service import Gateway
from gateway.settings import GatewaySettings
from simulator import _kernels as k
from simulator.engine import MODE_CODES

DOCS = Path(__file__).resolve().parents[2] / "docs"
AXES = ("roll", "pitch", "azimuth")
SETPOINT_MODES = {"stow", "neutral", "angle", "rate"}
AXIS_FIELD_MODE = {"angle_deg": "angle", "rate_dps": "rate"}  # the mode that uses the field


def _objects_in(text: str) -> list[str]:
    """The balanced ``{...}`` substrings of ``text`` (outermost only)."""
    out, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth:
            depth -= 1
            if depth == 0:
                out.append(text[start : i + 1])
    return out


def _alternatives(text: str) -> list[str]:
    """``"a" \\| "b" | "c"`` (a markdown table escapes the bar) as one text per choice."""
    pattern = re.compile(r'"[^"]*"(?:\s*\\?\|\s*"[^"]*")+')
    groups = [re.findall(r'"[^"]*"', m.group(0)) for m in pattern.finditer(text)]
    if not groups:
        return [text]
    out = []
    for choice in itertools.product(*groups):
        pieces = pattern.split(text)  # the text between the groups
        out.append("".join(p for pair in itertools.zip_longest(pieces, choice, fillvalue="")
                           for p in pair))
    return out


def _examples(docs: Path = DOCS) -> list[tuple[str, dict[str, Any]]]:
    """(where, object) for every JSON object a doc in ``docs`` shows."""
    found: list[tuple[str, dict[str, Any]]] = []
    for path in sorted(docs.glob("*.md")):
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"```(\w*)\n(.*?)```", text, re.S):
            where = f"{path.name}:{text.count(chr(10), 0, m.start()) + 2}"
            if m.group(1) == "json":
                with contextlib.suppress(ValueError):  # a shape with "..." placeholders
                    found.append((where, json.loads(m.group(2))))
            elif m.group(1) == "python":
                for node in ast.walk(ast.parse(m.group(2))):
                    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                            and node.func.attr == "dumps" and node.args
                            and isinstance(node.args[0], ast.Dict)):
                        found.append((where, ast.literal_eval(node.args[0])))
        prose = re.sub(r"```.*?```", "", text, flags=re.S)
        for m in re.finditer(r"`([^`\n]*\{[^`\n]*)`", prose):
            where = f"{path.name}:{text.count(chr(10), 0, text.index(m.group(0))) + 1}"
            for obj in _objects_in(m.group(1)):
                for variant in _alternatives(obj):
                    try:
                        value = json.loads(variant)
                    except ValueError:
                        continue
                    if isinstance(value, dict):
                        found.append((where, value))
    return found


def _kind(obj: dict[str, Any], config_sections: set[str]) -> str | None:
    if obj.get("mode") in SETPOINT_MODES and set(obj) <= {"mode", "ttl_s", *AXES}:
        return "setpoint"
    if set(obj) == {"action"}:
        return "mode"
    if obj and set(obj) <= config_sections and all(isinstance(v, dict) for v in obj.values()):
        return "config"
    return None  # a response, a file layout, a test vector: not a request


def _factory(settings: GatewaySettings) -> Gateway:
    return Gateway(settings, zenoh=False)


def _board_state(board: Any) -> tuple[int, list[float], list[bool]]:
    eng = board.engine
    return (eng.mode, [float(v) for v in eng.ctl[k.C_TARGET]],
            [bool(v > 0.5) for v in eng.ctl[k.C_LOCK]])


def _baseline(example: dict[str, Any]) -> dict[str, Any]:
    """The same setpoint shape with every given value changed, so the example must move it."""
    out: dict[str, Any] = {"mode": example["mode"]}
    for axis in AXES:
        if axis in example:
            given = example[axis]
            base: dict[str, Any] = {}
            for field, value in given.items():
                if field == "frame":
                    base[field] = "follow" if value == "lock" else "lock"
                else:
                    base[field] = value - 1.5 if value > 0 else value + 1.5
            out[axis] = base
    return out


def _check_setpoint(client: Any, board: Any, where: str, example: dict[str, Any]) -> None:
    mode = example["mode"]
    for axis in AXES:
        for field in example.get(axis, {}):
            used_in = AXIS_FIELD_MODE.get(field)
            assert used_in is None or used_in == mode, (
                f"{where}: {axis}.{field} has no effect in mode {mode} (the board uses "
                f"{field} only in mode {used_in}): {example}")
            assert field != "frame" or mode in ("angle", "rate"), (
                f"{where}: {axis}.frame has no effect in mode {mode}: {example}")
    if mode in ("angle", "rate"):
        r = client.put("/setpoint", json=_baseline(example))
        assert r.status_code == 200, (where, r.text)
    r = client.put("/setpoint", json=example)
    assert r.status_code == 200, (where, example, r.text)
    commanded = r.json()
    wait_for(lambda: board.engine.mode == MODE_CODES[mode])
    board_mode, target, lock = _board_state(board)
    for i, axis in enumerate(AXES):
        for field, value in example.get(axis, {}).items():
            assert commanded[axis][field] == value, (where, axis, field, commanded)
            if field == "frame":
                assert lock[i] == (value == "lock"), (where, axis, "frame", lock)
            else:  # degrees on REST, radians on the wire
                assert math.isclose(target[i], math.radians(value), abs_tol=2e-6), (
                    where, axis, field, target)
    if "ttl_s" in example:
        assert commanded["ttl_s"] == example["ttl_s"]
        assert board._ttl_deadline is not None  # noqa: SLF001 (the board's expiry timer)
    state = client.get("/state").json()["commanded"]
    for axis in AXES:
        for field, value in example.get(axis, {}).items():
            assert state[axis][field] == value, (where, axis, field, state)


# action -> (what to do first so that the action must change something, what it leads to)
_ACTIONS: dict[str, tuple[list[str], Any]] = {
    "arm": (["clear_faults", "disarm"],
            lambda b: b.engine.mode not in (k.MODE_DISARMED, k.MODE_ESTOP)),
    "disarm": (["clear_faults", "arm"], lambda b: b.engine.mode == k.MODE_DISARMED),
    "emergency_stop": (["clear_faults", "arm"], lambda b: b.engine.mode == k.MODE_ESTOP),
    "clear_faults": (["emergency_stop"],
                     lambda b: int(b.faults) == 0 and b.engine.mode == k.MODE_DISARMED),
}


def _check_realign(client: Any, board: Any, where: str, example: dict[str, Any]) -> None:
    """realign: one attitude reference reaches the board (the periodic ones are off here), once
    the estimator is trusted (503 not_ready while it aligns)."""
    applied = board.references_applied
    r = wait_for(
        lambda: (x := client.post("/mode", json=example)).status_code != 503 and (x,), timeout=30
    )[0]
    assert r.status_code == 200, (where, example, r.text)
    wait_for(lambda: board.references_applied > applied)


def _check_mode(client: Any, board: Any, where: str, example: dict[str, Any]) -> None:
    action = example["action"]
    if action == "realign":
        _check_realign(client, board, where, example)
        return
    assert action in _ACTIONS, (
        f"{where}: no check of what action {action!r} does: add it to _ACTIONS")
    before, reached = _ACTIONS[action]
    for step in before:
        assert client.post("/mode", json={"action": step}).status_code == 200
    assert not reached(board), f"{where}: the board is already where {action} leads"
    r = client.post("/mode", json=example)
    assert r.status_code == 200, (where, example, r.text)
    wait_for(lambda: reached(board))


def _leaves(doc: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    out = []
    for key, value in doc.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, (*prefix, key))
        else:
            out.append(((*prefix, key), value))
    return out


def _check_config(client: Any, gateway: Gateway, where: str, example: dict[str, Any]) -> None:
    before = client.get("/config").json()
    for path, value in _leaves(example):
        current: Any = before
        for key in path:
            current = current[key]
        assert current != value, f"{where}: {'.'.join(path)} is already {value!r} by default"
    r = client.patch("/config", json=example)
    assert r.status_code == 200, (where, example, r.text)
    after = client.get("/config").json()
    for path, value in _leaves(example):
        shown: Any = after
        running: Any = gateway.settings
        for key in path:
            shown = shown[key]
            running = running[key] if isinstance(running, dict) else getattr(running, key)
        assert shown == value and running == value, (where, path, shown, running)


def test_every_request_example_in_the_docs_is_accepted_and_takes_effect(
    tmp_path: Path,
) -> None:
    # The periodic attitude reference off, so that realign's one reference can be seen.
    settings = make_settings(
        tmp_path, simulator={"rate_hz": 1000.0}, commands={"send_attitude_reference": False}
    )
    with serve(settings, _factory) as served:
        client, gateway = served.client, served.gateway
        board = gateway.sim_board
        assert board is not None
        sections = set(client.get("/config").json())
        examples = [(w, o, _kind(o, sections)) for w, o in _examples()]
        kinds = [kind for _, _, kind in examples]
        # the extraction found the requests the docs are known to show (more may be added)
        assert kinds.count("setpoint") >= 3 and kinds.count("config") >= 2, examples
        assert {o["action"] for _, o, kind in examples if kind == "mode"} >= {*_ACTIONS, "realign"}
        wait_for(lambda: client.get("/health").json()["link_up"])
        for where, obj, kind in examples:
            if kind == "mode":
                _check_mode(client, board, where, obj)
        assert client.post("/mode", json={"action": "arm"}).status_code == 200
        for where, obj, kind in examples:
            if kind == "setpoint":
                _check_setpoint(client, board, where, obj)
        for where, obj, kind in examples:
            if kind == "config":
                _check_config(client, gateway, where, obj)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('`{"action": "arm" \\| "disarm"}`', [{"action": "arm"}, {"action": "disarm"}]),
        ('`PATCH /config {"publish": {"attitude_hz": 50}}`', [{"publish": {"attitude_hz": 50}}]),
        ('`{"detail": "..."}` and `{"ok": true, ...}`', [{"detail": "..."}]),
    ],
)
def test_the_extractor_reads_inline_examples(
    tmp_path: Path, text: str, expected: list[Any]
) -> None:
    (tmp_path / "x.md").write_text(f"Some prose {text} and more.\n", encoding="utf-8")
    assert [o for _, o in _examples(tmp_path)] == expected
