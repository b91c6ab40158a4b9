"""The live page at ``/`` in a real browser: Debian's chromium, headless, driven by Playwright.

Every request the page makes to anything but 127.0.0.1 is aborted (the lab network has no
internet), and the test fails if one was even attempted. The gateway runs the simulator on a
rolling ship, behind a bearer token, under real uvicorn.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from gateway_helpers import Served, make_settings, serve, wait_for
from playwright.sync_api import Browser, Page, Route, sync_playwright

CHROMIUM = os.environ.get("STABPLAT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "page-token"
SETPOINT_TOLERANCE_DEG = 0.5
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    settings = make_settings(
        tmp_path_factory.mktemp("page"),
        device="pagesim",
        http={"token": TOKEN},
        simulator={"scenario": "ship", "seed": 3},
    )
    with serve(settings, token=TOKEN) as s:
        wait_for(lambda: s.client.get("/state").json()["attitude"] is not None, timeout=90)
        yield s


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    assert Path(CHROMIUM).exists(), f"{CHROMIUM} is missing: `make test` installs it on Debian"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        yield b
        b.close()


class OfflinePage:
    """A page whose requests to anywhere but 127.0.0.1 are aborted and remembered."""

    def __init__(self, browser: Browser, base_url: str) -> None:
        self.context = browser.new_context(
            base_url=base_url, viewport={"width": 1400, "height": 900}
        )
        self.outside: list[str] = []
        self.failed: list[str] = []
        self.context.route("**/*", self._route)
        self.page: Page = self.context.new_page()
        self.page.on(
            "requestfailed",
            lambda r: None if r.url.endswith("/live") else self.failed.append(r.url),
        )

    def _route(self, route: Route) -> None:
        if urlsplit(route.request.url).hostname == "127.0.0.1":
            route.continue_()
        else:
            self.outside.append(route.request.url)
            route.abort()

    def text(self, selector: str) -> str:
        return (self.page.text_content(selector) or "").strip()

    def number(self, selector: str) -> float | None:
        text = self.text(selector)
        return None if text in ("", "—") else float(text)

    def answer(self, label: str, ok: bool | None = True) -> str:
        """The page's answer to the command ``label`` (it shows "label: sending" until then)."""

        def done() -> str | None:
            text = self.text("#message")
            started = text.startswith((f"{label}: ", f"{label} refused"))
            return text if started and text != f"{label}: sending" else None

        text: str = wait_for(done, timeout=30)
        if ok is not None:
            assert (text == f"{label}: ok") is ok, text
        return text

    def close(self) -> None:
        self.context.close()


@pytest.fixture()
def page(browser: Browser, served: Served) -> Iterator[OfflinePage]:
    p = OfflinePage(browser, str(served.client.base_url))
    yield p
    p.close()
    assert p.outside == [], f"the page asked for assets outside the gateway: {p.outside}"
    assert p.failed == [], f"requests failed: {p.failed}"


def _state(served: Served) -> dict[str, object]:
    return served.client.get("/state").json()  # type: ignore[no-any-return]


def test_page_shows_live_attitude_offline(page: OfflinePage, served: Served) -> None:
    page.page.goto("/")
    first = wait_for(lambda: page.number("#att-roll"), timeout=20)
    assert page.text("#device") == "pagesim"
    assert page.text("#link") == "live"
    rolls = {first}
    wait_for(lambda: rolls.add(page.number("#att-roll")) or len(rolls) > 5, timeout=20)
    # what the page draws is the gateway's estimate of the rolling ship, not a constant
    state = _state(served)
    truth_roll = state["attitude"]["euler_deg"][0]  # type: ignore[index]
    assert max(rolls) - min(rolls) > 0.05, rolls
    assert abs(page.number("#att-roll") - truth_roll) < 5.0  # type: ignore[operator]
    transform = page.page.get_attribute("#horizon-ball", "transform")
    assert transform is not None and transform.startswith("rotate(")
    wait_for(lambda: page.text("#health-ok") in ("ok", "not ok"), timeout=10)
    assert int(page.text("#counter-table tr:nth-child(2) td")) > 0  # frames ok


def test_docs_work_offline(page: OfflinePage) -> None:
    page.page.goto("/docs")
    page.page.wait_for_selector(".swagger-ui .info .title", timeout=20000)
    assert "stabplat gateway" in page.text(".swagger-ui .info .title")
    page.page.wait_for_selector("#operations-live-get_live_live_get", timeout=20000)


def test_wrong_token_refused_then_form_setpoint_moves_gimbal(
    page: OfflinePage, served: Served
) -> None:
    p = page.page
    p.goto("/")
    wait_for(lambda: page.number("#att-roll") is not None, timeout=20)
    # no token yet: the first command asks for one; the right one arms the board
    p.click("button[data-action=arm]")
    p.fill("#token-input", TOKEN)
    p.click("#token-dialog button[value=ok]")
    page.answer("arm")
    wait_for(lambda: _state(served)["servo"]["board_mode"] != "disarmed", timeout=10)  # type: ignore[index]
    # a wrong token: asked again, refused again, and the board stays armed
    p.click("#token-button")
    p.fill("#token-input", "not-the-token")
    p.click("#token-dialog button[value=ok]")
    p.click("button[data-action=disarm]")
    p.click("#token-dialog button[value=ok]")  # the page asks once more; the same wrong token
    assert "refused (401)" in page.answer("disarm", ok=False)
    time.sleep(0.5)
    assert _state(served)["servo"]["board_mode"] != "disarmed"  # type: ignore[index]
    p.click("#token-button")
    p.fill("#token-input", TOKEN)
    p.click("#token-dialog button[value=ok]")

    p.select_option("select[name=mode]", "angle")
    p.fill("input[name=pitch-angle]", "10")
    p.select_option("select[name=pitch-frame]", "follow")
    p.fill("input[name=azimuth-angle]", "-15")
    p.select_option("select[name=azimuth-frame]", "follow")
    # The simulated board can latch a fault (TORQUE_LIMIT while the ship throws it about,
    # HEARTBEAT_LOST on a starved host) and then refuses setpoints with FAULT_ACTIVE, as a real
    # one would: the operator clears faults and sends again, from the page.
    for _ in range(3):
        p.click("button[data-action=clear_faults]")
        page.answer("clear_faults")
        p.click("#setpoint-form button[type=submit]")
        answer = page.answer("setpoint", ok=None)
        if answer == "setpoint: ok":
            break
        assert "FAULT_ACTIVE" in answer, answer
    assert answer == "setpoint: ok", answer

    def on_target() -> dict[str, object] | None:
        state = _state(served)
        gimbal = state["servo"]["gimbal_deg"]  # type: ignore[index]
        near = abs(gimbal[1] - 10.0) < SETPOINT_TOLERANCE_DEG
        azimuth_error = (gimbal[2] + 15.0 + 180.0) % 360.0 - 180.0  # encoder: 0..360 or ±180
        return state if near and abs(azimuth_error) < SETPOINT_TOLERANCE_DEG else None

    state = wait_for(on_target, timeout=15)
    assert state["commanded"]["pitch"]["angle_deg"] == 10.0  # type: ignore[index]
    assert page.text("#cmd-pitch") == "10.00"
    wait_for(lambda: abs(page.number("#gim-pitch") - 10.0) < 1.0, timeout=5)  # type: ignore[operator]


def test_emergency_stop_from_the_page(page: OfflinePage, served: Served) -> None:
    p = page.page
    p.goto("/")
    p.evaluate(f"sessionStorage.setItem('stabplat-token', {TOKEN!r})")
    wait_for(lambda: page.number("#att-roll") is not None, timeout=20)
    p.click("button[data-action=arm]")
    page.answer("arm")
    p.click("#estop")
    page.answer("emergency stop")
    wait_for(lambda: _state(served)["servo"]["board_mode"] == "estop", timeout=10)  # type: ignore[index]
    p.wait_for_selector("#mode:has-text('estop')", timeout=20000)
    p.click("button[data-action=clear_faults]")
    page.answer("clear_faults")
    wait_for(lambda: _state(served)["servo"]["board_mode"] != "estop", timeout=10)  # type: ignore[index]


def test_realign_shows_the_gateway_answer(page: OfflinePage) -> None:
    p = page.page
    p.goto("/")
    p.evaluate(f"sessionStorage.setItem('stabplat-token', {TOKEN!r})")
    p.click("button[data-action=realign]")
    # ok where the gateway has the realign action, its refusal (and why) where it does not
    text = page.answer("realign", ok=None)
    assert text == "realign: ok" or ("refused" in text and "action" in text), text


def test_live_stream_carries_the_zenoh_json(served: Served) -> None:
    """GET /live without a browser: every event parses as the model of its Zenoh key."""
    from gateway import models as m

    models = {"attitude": m.Attitude, "servo": m.Servo, "drift": m.Drift, "health": m.Health}
    models |= {"stats": m.Stats}
    seen: dict[str, int] = {}
    with served.client.stream("GET", "/live", params={"hz": 50}) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        lines = stream.iter_lines()
        name = ""
        for line in lines:
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                seen[name] = seen.get(name, 0) + 1
                if name in models:
                    assert models[name].model_validate_json(line[6:]).device == "pagesim"
                elif name == "commanded" and line[6:] != "null":
                    m.Commanded.model_validate_json(line[6:])
            if seen.get("stats", 0) >= 2:
                break
    assert {"hello", "attitude", "servo", "drift", "health", "stats", "commanded"} <= set(seen)
    assert seen["hello"] == 1 and seen["commanded"] >= 1
    assert seen["attitude"] > seen["stats"]  # the fast events come at the stream rate
