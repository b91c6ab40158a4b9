"""`stabplat run` as users start it: real processes, stopped by signals, and its mistakes.

A process on the built-in simulator (or a port that is not there), stopped by SIGTERM or
SIGINT: it exits 0 within STOP_WITHIN_S (+ margin) even with a command in flight, and
without a traceback. Each mistake a user makes is one line on stderr naming the culprit.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from gateway_helpers import free_port, wait_for

from gateway.cli import main

ROOT = Path(__file__).resolve().parents[2]
STOP_BOUND_S = 3.0  # issue #14: a requested stop ends the process within 3 s


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("STABPLAT_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return {**env, **extra}


def _answers(http: int) -> httpx.Response | None:
    try:
        return httpx.get(f"http://127.0.0.1:{http}/health", timeout=2)
    except httpx.HTTPError:
        return None


def _running(http: int) -> bool:
    """REST answers and the gateway behind it runs (REST answers while it is built)."""
    h = _answers(http)
    return h is not None and not any(r.startswith("starting") for r in h.json().get("reasons", []))


@contextmanager
def _gateway(args: list[str], env: dict[str, str], http: int) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "run", "--http", f"127.0.0.1:{http}", *args],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        wait_for(lambda: _answers(http) or proc.poll() is not None, timeout=90, interval=0.2)
        assert proc.poll() is None, proc.communicate()[0]
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _stop(proc: subprocess.Popen[str], *signals: signal.Signals) -> tuple[float, str]:
    """Send the signals (0.2 s apart); seconds from the first to the exit, and the output."""
    started = time.monotonic()
    for i, sig in enumerate(signals):
        if i:
            time.sleep(0.2)
        proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    return time.monotonic() - started, out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_run_on_the_simulator_logs_endpoints_and_stops_with_status_0(
    tmp_path: Path, sig: signal.Signals
) -> None:
    http, zport = free_port(), free_port()
    config = tmp_path / "s.toml"
    config.write_text("[publish]\nattitude_hz = 50\n")
    args = ["--zenoh-listen", f"tcp/127.0.0.1:{zport}", "--config", str(config)]
    with _gateway(args, _env(), http) as proc:
        wait_for(lambda: (r := _answers(http)) is not None and r.status_code == 200, timeout=60)
        took, out = _stop(proc, sig)
    assert proc.returncode == 0, out
    assert took < STOP_BOUND_S, out
    assert "Application shutdown complete" in out
    assert f"REST on http://127.0.0.1:{http}" in out
    assert f"listening on tcp/127.0.0.1:{zport}" in out
    assert f"settings from {config.resolve()}" in out  # the start-up log names its file
    assert '"GET /health HTTP/1.1"' not in out  # no access log unless --access-log
    assert "Traceback" not in out


def test_client_mode_without_a_router_serves_rest_and_stops_with_a_command_in_flight(
    tmp_path: Path,
) -> None:
    http, closed = free_port(), free_port()  # nothing listens on `closed`
    env = _env(
        STABPLAT_ZENOH__MODE="client",
        STABPLAT_COMMANDS__ACK_TIMEOUT_S="5",  # the command below stays in flight for 55 s
        STABPLAT_COMMANDS__RETRIES="10",
    )
    args = ["--zenoh-connect", f"tcp/127.0.0.1:{closed}", "--port", str(tmp_path / "ttyGONE"),
            "--access-log"]  # fmt: skip
    with _gateway(args, env, http) as proc:
        waiting = f"waiting for the Zenoh router at tcp/127.0.0.1:{closed}"

        def says_waiting() -> httpx.Response | None:
            h = _answers(http)  # "starting: ..." first, while the gateway is built
            return h if h is not None and waiting in h.json().get("reasons", []) else None

        health = wait_for(says_waiting, timeout=60, interval=0.2)
        assert health.status_code == 503
        assert health.json()["link_up"] is False
        in_flight = threading.Thread(
            target=lambda: _post_quietly(f"http://127.0.0.1:{http}/mode", {"action": "arm"}),
            daemon=True,
        )
        in_flight.start()
        time.sleep(0.5)
        took, out = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 0, out
    assert took < STOP_BOUND_S, out
    assert '"GET /health HTTP/1.1" 503' in out  # --access-log turns it on
    assert "Traceback" not in out


def test_a_double_ctrl_c_with_a_command_in_flight_exits_0_without_a_traceback(
    tmp_path: Path,
) -> None:
    http = free_port()
    env = _env(STABPLAT_COMMANDS__ACK_TIMEOUT_S="5", STABPLAT_COMMANDS__RETRIES="10")
    args = ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--port", str(tmp_path / "ttyX")]
    with _gateway(args, env, http) as proc:
        in_flight = threading.Thread(
            target=lambda: _post_quietly(f"http://127.0.0.1:{http}/mode", {"action": "arm"}),
            daemon=True,
        )
        in_flight.start()
        time.sleep(0.5)
        took, out = _stop(proc, signal.SIGINT, signal.SIGINT)
    assert proc.returncode == 0, out
    assert took < STOP_BOUND_S, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out


def _post_quietly(url: str, body: dict[str, str]) -> None:
    with contextlib.suppress(httpx.HTTPError):  # the server goes away mid-request, on purpose
        httpx.post(url, json=body, timeout=60)


def test_make_run_stops_without_a_make_error(tmp_path: Path) -> None:
    # Ctrl-C in a terminal, or a service manager stopping the group: every process gets it.
    venv = Path(sys.executable).parent.parent
    http = free_port()
    args = f"--http 127.0.0.1:{http} --zenoh-listen tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        ["make", "--no-print-directory", "run", f"VENV={venv}", "-o", f"{venv}/.installed-run",
         f"ARGS={args}"],
        cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        wait_for(lambda: _running(http) or proc.poll() is not None, timeout=90, interval=0.2)
        assert proc.poll() is None, proc.communicate()[0]
        os.killpg(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert "Application shutdown complete" in out
    assert "make: ***" not in out, out
    assert "Traceback" not in out


# --- mistakes: one line naming the culprit, status 2, no traceback ----------------------------


def _mistake(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["run", *argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stabplat run: "), err
    return lines[0]


def test_a_missing_or_unusable_config_file_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.toml"
    assert f"config file {missing} not found" in _mistake(capsys, "--config", str(missing))
    assert "is a directory" in _mistake(capsys, "--config", str(tmp_path))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    assert f"config file {deep} is nested too deeply" in _mistake(capsys, "--config", str(deep))
    broken = tmp_path / "broken.toml"
    broken.write_text("[serial\nbaud = 1\n")
    assert f"config file {broken} is not valid TOML" in _mistake(capsys, "--config", str(broken))


def test_a_config_file_named_by_the_environment_may_be_absent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The container names /data/stabplat.toml on an empty volume; PATCH /config creates it.
    monkeypatch.setenv("STABPLAT_CONFIG_FILE", str(tmp_path / "later.toml"))
    line = _mistake(capsys, "--log-level", "LOUD")  # gets past the file, stops at the next check
    assert "log_level" in line


def test_bad_flags_name_the_setting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "s.toml"
    config.touch()
    line = _mistake(capsys, "--config", str(config), "--log-level", "LOUD")
    assert "log_level" in line and "LOUD" in line and "DEBUG" in line
    line = _mistake(capsys, "--config", str(config), "--baud", "-5")
    assert "serial.baud" in line
    line = _mistake(capsys, "--config", str(config), "--zenoh-listen", "foo")
    assert "zenoh.listen" in line and "'foo'" in line and "tcp/127.0.0.1:7447" in line
    line = _mistake(capsys, "--config", str(config), "--zenoh-connect", "tcp/127.0.0.1")
    assert "zenoh.connect" in line and "HOST:PORT" in line


def test_an_unparseable_environment_variable_is_named_with_the_json_expected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STABPLAT_ZENOH__CONNECT", "tcp/10.0.0.2:7447")
    monkeypatch.setenv("STABPLAT_CONFIG_FILE", str(tmp_path / "absent.toml"))  # may be absent
    line = _mistake(capsys)
    assert line.startswith("stabplat run: STABPLAT_ZENOH__CONNECT must be JSON")
    assert """STABPLAT_ZENOH__CONNECT='["tcp/10.0.0.2:7447"]'""" in line


def test_zenoh_and_rest_ports_in_use_are_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    config = tmp_path / "s.toml"
    config.touch()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        line = _mistake(capsys, "--config", str(config), "--http", f"127.0.0.1:{free_port()}",
                        "--zenoh-listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
        assert f"Zenoh cannot listen on 127.0.0.1:{port}" in line and "in use" in line
        line = _mistake(capsys, "--config", str(config), "--http", f"127.0.0.1:{port}")
        assert f"REST cannot listen on 127.0.0.1:{port}" in line and "in use" in line
    line = _mistake(capsys, "--config", str(config), "--http", f"127.0.0.1:{free_port()}",
                    "--zenoh-listen", "tcp/no-such-host.invalid:7447")  # fmt: skip
    assert "no-such-host.invalid" in line


def test_a_misspelled_variable_is_named_with_the_closest_setting(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    config = tmp_path / "s.toml"
    config.touch()
    # Inside a section the settings refuse it: the refusal names the variable.
    monkeypatch.setenv("STABPLAT_SERIAL__BUAD", "115200")
    line = _mistake(capsys, "--config", str(config))
    assert "STABPLAT_SERIAL__BUAD" in line and "did you mean STABPLAT_SERIAL__BAUD?" in line
    monkeypatch.delenv("STABPLAT_SERIAL__BUAD")
    # At the top level it would be ignored: a warning says so.
    monkeypatch.setenv("STABPLAT_DEVICES", "mast1")
    with socket.socket() as busy:  # something to stop it before it serves
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        _mistake(capsys, "--config", str(config), "--http", f"127.0.0.1:{busy.getsockname()[1]}")
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("STABPLAT_DEVICES" in w and "STABPLAT_DEVICE?" in w for w in warned), warned


def test_an_unparseable_variable_is_reported_fast_by_a_real_process(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run"],
        cwd=tmp_path, env=_env(STABPLAT_ZENOH__CONNECT="tcp/10.0.0.2:7447"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.count("\n") == 1 and "STABPLAT_ZENOH__CONNECT" in result.stderr


def test_a_failed_start_up_is_logged_in_one_line() -> None:
    from gateway.run_cli import _OneLineStartupErrors

    try:
        raise RuntimeError("Can not create a new TCP listener bound to tcp/127.0.0.1:7447 at "
                           "/root/.cargo/git/checkouts/zenoh/io/tcp.rs:61. in use")  # fmt: skip
    except RuntimeError:
        record = logging.LogRecord(
            "uvicorn.error", logging.ERROR, __file__, 1, "Traceback (most recent call last):\n"
            '  File "x.py", line 1\nzenoh.ZError: listener failed at /root/x.rs:3.', None, None,
        )  # fmt: skip
        with_exc = logging.LogRecord(
            "uvicorn.error", logging.ERROR, __file__, 1, "Exception in 'lifespan'", None,
            sys.exc_info(),
        )  # fmt: skip
    one_line = _OneLineStartupErrors()
    assert one_line.filter(record) and one_line.filter(with_exc)
    assert record.getMessage() == "the gateway could not start: zenoh.ZError: listener failed"
    assert with_exc.exc_info is None and "\n" not in with_exc.getMessage()
    assert with_exc.getMessage().startswith("the gateway could not start: Can not create")
    assert ".rs:" not in with_exc.getMessage()
