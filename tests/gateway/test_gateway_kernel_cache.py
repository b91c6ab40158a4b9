"""The kernel-cache children of a first start (gateway/kernel_cache.py): which start when.

The children here are short real processes standing in for the compiling ones (a real cold
compile takes a minute), so the scheduling is what is tested, fast: the next group starts as
soon as any child ends, a fill begun early by ``stabplat run`` is joined rather than repeated,
and a stop starts no further child.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from gateway_helpers import make_settings

from gateway import kernel_cache
from gateway.settings import GatewaySettings


def _child(tmp_path: Path, sleep_s: dict[str, float]):  # type: ignore[no-untyped-def]
    """A `_child_command` whose child for group G writes `G.start`, sleeps, writes `G.end`
    (wall-clock times), and the list of the groups spawned, in order."""
    spawned: list[str] = []

    def command(group: str, payload: str) -> list[str]:
        spawned.append(group)
        code = (
            "import pathlib, sys, time\n"
            "d, g, s = pathlib.Path(sys.argv[1]), sys.argv[2], float(sys.argv[3])\n"
            "(d / (g + '.start')).write_text(repr(time.time()))\n"
            "time.sleep(s)\n"
            "(d / (g + '.end')).write_text(repr(time.time()))\n"
        )
        return [sys.executable, "-c", code, str(tmp_path), group, str(sleep_s.get(group, 0))]

    return command, spawned


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch) -> None:
    """No early fill and no stop carried over from another test."""
    monkeypatch.setattr(kernel_cache, "_early", {})
    monkeypatch.setattr(kernel_cache, "_stops", [])
    monkeypatch.setattr(kernel_cache, "_children", [])


def _stamp(tmp_path: Path, name: str) -> float:
    return float((tmp_path / name).read_text())


def test_the_next_group_starts_when_any_child_ends(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh: None
) -> None:
    # two cores: "slow" and "quick" start at once; "last" must not wait for "slow"
    command, spawned = _child(tmp_path, {"slow": 4.0})
    monkeypatch.setattr(kernel_cache, "_child_command", command)
    monkeypatch.setattr(kernel_cache, "cold_groups", lambda s: ["slow", "quick", "last"])
    monkeypatch.setattr(kernel_cache.os, "cpu_count", lambda: 2)
    filled = kernel_cache.fill_cold_cache(GatewaySettings())
    assert filled == ["slow", "quick", "last"]
    assert spawned == ["slow", "quick", "last"]
    assert _stamp(tmp_path, "last.end") < _stamp(tmp_path, "slow.end") - 1.0


def test_a_fill_begun_early_is_joined_not_repeated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh: None
) -> None:
    command, spawned = _child(tmp_path, {"estimator": 1.0})
    monkeypatch.setattr(kernel_cache, "_child_command", command)
    monkeypatch.setattr(kernel_cache, "cold_groups", lambda s: ["estimator", "gateway"])
    monkeypatch.setattr(kernel_cache, "probably_cold", lambda s: True)
    settings = GatewaySettings()
    asked: list[str] = []

    def lever() -> tuple[float, float, float]:
        asked.append(threading.current_thread().name)
        return 0.05, 0.05, 0.05

    kernel_cache.start_early(settings, lever)
    kernel_cache.start_early(settings, lever)  # a second call adds nothing
    meanwhile: list[float] = []
    filled = kernel_cache.fill_cold_cache(settings, meanwhile=lambda: meanwhile.append(1.0))
    assert filled == ["estimator", "gateway"]
    assert spawned == ["estimator", "gateway"]  # once each
    assert meanwhile == [1.0]
    assert asked == ["stabplat-kernel-cache"]  # computed on the early thread, not the caller's
    assert (tmp_path / "estimator.end").exists()  # the join waited for the children

    # other settings (a fresh object) are not the early fill's: they fill on their own
    kernel_cache.fill_cold_cache(GatewaySettings())
    assert spawned == ["estimator", "gateway", "estimator", "gateway"]


def test_a_stop_ends_the_children_and_starts_no_other(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh: None
) -> None:
    command, spawned = _child(tmp_path, {"estimator": 30.0})
    monkeypatch.setattr(kernel_cache, "_child_command", command)
    monkeypatch.setattr(kernel_cache, "cold_groups", lambda s: ["estimator", "gateway"])
    monkeypatch.setattr(kernel_cache.os, "cpu_count", lambda: 1)
    monkeypatch.setattr(kernel_cache, "probably_cold", lambda s: True)
    settings = GatewaySettings()
    kernel_cache.start_early(settings, lambda: (0.05, 0.05, 0.05))
    deadline = time.monotonic() + 20.0
    while not (tmp_path / "estimator.start").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    stopped = time.monotonic()
    kernel_cache.stop_children()
    kernel_cache._early[id(settings)][1].join(10.0)
    assert time.monotonic() - stopped < 10.0
    assert spawned == ["estimator"]
    assert not (tmp_path / "estimator.end").exists()
    # the stop ended that fill only: a later one (another start in this process) has children
    monkeypatch.setattr(kernel_cache, "cold_groups", lambda s: ["gateway"])
    assert kernel_cache.fill_cold_cache(GatewaySettings()) == ["gateway"]
    assert spawned == ["estimator", "gateway"]
    assert (tmp_path / "gateway.end").exists()


def test_another_kernel_module_is_compiled_by_its_warm_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "extra_kernels_for_test.py").write_text(
        "CALLS = []\ndef warm_up():\n    CALLS.append(1)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(kernel_cache.GROUPS, "extra", "extra_kernels_for_test")
    kernel_cache.fill_group("extra", {})
    import extra_kernels_for_test  # type: ignore[import-not-found]

    assert extra_kernels_for_test.CALLS == [1]
    (tmp_path / "no_warm_up_for_test.py").write_text("X = 1\n")
    monkeypatch.setitem(kernel_cache.GROUPS, "bare", "no_warm_up_for_test")
    with pytest.raises(ValueError, match="no warm_up"):
        kernel_cache.fill_group("bare", {})
    with pytest.raises(ValueError, match="unknown kernel group"):
        kernel_cache.fill_group("nonesuch", {})


_IMPORTED_MONO = time.monotonic()  # this process started before this module was imported


def test_launch_times_count_from_the_process_start() -> None:
    from gateway.runtime import Startup, _process_age_s

    age = _process_age_s()
    assert age is not None  # Linux: /proc and CLOCK_BOOTTIME
    assert age >= time.monotonic() - _IMPORTED_MONO - 0.02  # starttime has 10 ms ticks
    startup = Startup(GatewaySettings(), lambda s: None)
    assert startup.launched_mono <= _IMPORTED_MONO + 0.02


@pytest.mark.parametrize("group", ["estimator", "simulator", "gateway"])
def test_the_cheap_warm_check_looks_where_numba_keeps_the_stamps(group: str) -> None:
    # start_early skips a warm start by this check, which imports neither numba nor the
    # kernels: it must name the very file (and text) numba's own cache path gives
    real = kernel_cache._stamp(group)
    assert real is not None
    assert kernel_cache._expected_stamp(group) == (real[0], real[1])


def test_the_cheap_check_calls_an_empty_cache_cold(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh: None
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernel_cache.probably_cold(GatewaySettings())
    # and a warm one warm: every stamp where it would be, with what it would say
    for group in kernel_cache.GROUPS:
        path, text = kernel_cache._expected_stamp(group)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert not kernel_cache.probably_cold(GatewaySettings())
    command, spawned = _child(tmp_path, {})
    monkeypatch.setattr(kernel_cache, "_child_command", command)
    kernel_cache.start_early(GatewaySettings(), lambda: (0.05, 0.05, 0.05))
    assert kernel_cache._early == {} and spawned == []  # warm: no thread, no child


class _Compiles:
    """numba's ``numba:compile`` events (a compile, never a load from the cache) of the
    kernels of our packages, by ``module.function``."""

    def __init__(self) -> None:
        from numba.core import event

        class Listener(event.Listener):
            def on_start(inner, ev: Any) -> None:  # noqa: N805
                func = getattr(ev.data["dispatcher"], "py_func", None)
                module = getattr(func, "__module__", "") or ""
                if module.split(".")[0] in ("estimator", "simulator", "gateway", "protocol"):
                    self.names.append(f"{module}.{func.__qualname__}")  # type: ignore[union-attr]

            def on_end(inner, ev: Any) -> None:  # noqa: N805
                pass

        self.names: list[str] = []
        self.listener = Listener()


class _FirstEstimate:
    name = "first-estimate"

    def __init__(self) -> None:
        self.seen = threading.Event()

    def submit(self, batch: Any) -> None:
        if batch.estimate is not None:
            self.seen.set()


def test_the_groups_warm_ups_compile_every_kernel_the_gateway_runs(tmp_path: Path) -> None:
    # What the children of a first start compile must be all the gateway calls, signature
    # for signature (layout, read-only, int or float): whatever is left compiles in the
    # gateway's own process on its first frames, holding the GIL (a one-sample frame's tick
    # layout did, 0.3 s on the critical path of every first start)
    from numba.core import event

    from gateway.run_cli import _lever_arm
    from gateway.runtime import build_gateway

    settings = make_settings(tmp_path)
    job = kernel_cache._job(settings, _lever_arm(settings))
    for group in kernel_cache.GROUPS:  # compiled here, or loaded from a warm cache
        kernel_cache.fill_group(group, job)
    compiles = _Compiles()
    first = _FirstEstimate()
    with event.install_listener("numba:compile", compiles.listener):
        gateway = build_gateway(settings)
        gateway.pipeline.add_listener(first)
        gateway.__enter__()
        try:
            assert first.seen.wait(30.0), "no estimate within 30 s"
            time.sleep(0.5)  # a few more reads: one frame, several frames joined
        finally:
            gateway.__exit__(None, None, None)
    assert compiles.names == []
