"""``stabplat run``: the gateway service (serial, simulator or a recording in; Zenoh and REST out).

Flags map onto the one settings model (gateway.settings) as the highest-precedence source;
the rest comes from ``STABPLAT_*`` variables, the TOML file and defaults. uvicorn runs the
REST app, whose lifespan opens and closes everything; Ctrl-C and SIGTERM stop it cleanly
(status 0, within ``STOP_WITHIN_S``). A mistake in the settings, the config file or the
environment is one line on stderr and status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gateway.settings import GatewaySettings

__all__ = ["register", "cli_overrides", "run", "STOP_WITHIN_S"]

STOP_WITHIN_S = 2.5  # a requested stop ends the process within this (seconds)
GRACEFUL_S = 1  # of which open requests may take this long (uvicorn takes whole seconds)


def register(subparsers: Any) -> None:
    """Add ``run`` to the ``stabplat`` parser."""
    parser = subparsers.add_parser(
        "run",
        help="run the gateway (serial port or built-in simulator -> Zenoh and REST)",
        description=(
            "Run the gateway: read the board (or the built-in simulator when no --port is "
            "given, or a recording with --port replay:FILE), estimate attitude and drift, "
            "publish on Zenoh under stabplat/<device>/, "
            "and serve REST (OpenAPI at /docs). Settings: defaults < TOML file < STABPLAT_* "
            "environment < these flags."
        ),
    )
    parser.add_argument(
        "--port",
        help="serial port (a pattern such as '/dev/ttyUSB*' is matched again on every "
        "reconnect), pyserial URL (socket://host:port), or replay:FILE[?speed=X] to play "
        "a recording (speed 1: recorded time, 0: as fast as possible)",
    )
    parser.add_argument("--baud", type=int, help="baud rate (default 2000000, 8N1)")
    parser.add_argument("--device", help="device name in the Zenoh keys (default: sim or port)")
    parser.add_argument("--http", metavar="HOST:PORT", help="REST address (default 127.0.0.1:8000)")
    parser.add_argument(
        "--zenoh-listen",
        metavar="ENDPOINT",
        action="append",
        help="Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--zenoh-connect",
        metavar="ENDPOINT",
        action="append",
        help="Zenoh endpoint (router) to connect to (repeatable)",
    )
    parser.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")
    parser.add_argument(
        "--config", metavar="FILE", help="TOML settings file (default stabplat.toml)"
    )
    parser.add_argument("--token", help="bearer token required for every mutating REST request")
    parser.add_argument(
        "--security",
        choices=["open", "token", "tls"],
        help="who may command and publish on Zenoh (docs/security.md; default open)",
    )
    parser.add_argument("--read-token", help="bearer token required for the GET endpoints")
    parser.add_argument(
        "--cert", metavar="PEM", help="the gateway's certificate (HTTPS, Zenoh TLS)"
    )
    parser.add_argument("--key", metavar="PEM", help="the gateway's private key")
    parser.add_argument("--ca", metavar="PEM", help="the CA certificate that signs the clients")
    parser.add_argument(
        "--record",
        metavar="FILE",
        help="record the raw bytes received to FILE (replay with --port replay:FILE)",
    )
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING, ERROR or CRITICAL")
    parser.add_argument(
        "--access-log",
        action="store_true",
        help="log every HTTP request (uvicorn's access log; off by default)",
    )
    parser.add_argument(
        "--record-mcap",
        metavar="FILE",
        help="also write an MCAP file (wire bytes, imu, attitude, servo, health; viz extra)",
    )
    parser.add_argument(
        "--foxglove",
        metavar="HOST:PORT",
        help="serve a Foxglove WebSocket on HOST:PORT (attitude transform, plots; viz extra)",
    )
    parser.set_defaults(func=run)


def _viz_sinks(args: argparse.Namespace) -> list[Any]:
    """The sinks --record-mcap and --foxglove ask for (RuntimeError names a missing extra)."""
    from gateway.sink import attached

    sinks: list[Any] = []
    path = getattr(args, "record_mcap", None)
    if path is not None:
        from gateway.mcap_sink import McapSink, require_mcap

        require_mcap()
        sinks.append(lambda gw: attached(McapSink(path, gw), gw))
    where = getattr(args, "foxglove", None)
    if where is not None:
        from gateway.foxglove_server import FoxgloveSink, require_foxglove
        from gateway.settings import parse_host_port

        require_foxglove()
        host, port = parse_host_port(where)
        sinks.append(lambda gw: attached(FoxgloveSink(gw, host, port), gw, raw=False))
    return sinks


def cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The flags that were given, shaped like the settings model."""
    from gateway.settings import parse_host_port

    out: dict[str, Any] = {}

    def put(section: str | None, key: str, value: Any) -> None:
        if value is None:
            return
        if section is None:
            out[key] = value
        else:
            out.setdefault(section, {})[key] = value

    put(None, "config_file", args.config)
    put(None, "device", args.device)
    put(None, "log_level", args.log_level)
    put("serial", "port", args.port)
    put("serial", "baud", args.baud)
    put("record", "file", args.record)
    if args.http:
        host, port = parse_host_port(args.http)
        put("http", "host", host)
        put("http", "port", port)
    put("http", "token", args.token)
    put("zenoh", "listen", args.zenoh_listen)
    put("zenoh", "connect", args.zenoh_connect)
    put("zenoh", "config_file", args.zenoh_config)
    put("security", "mode", getattr(args, "security", None))
    put("security", "read_token", getattr(args, "read_token", None))
    put("security", "cert_file", getattr(args, "cert", None))
    put("security", "key_file", getattr(args, "key", None))
    put("security", "ca_file", getattr(args, "ca", None))
    return out


def _source_problem(settings: Any) -> str | None:
    """Why the replay file or the recording target cannot work (checked before starting)."""
    import tempfile
    from pathlib import Path

    from gateway.recording import check_replay, is_replay_port

    port = settings.serial.port
    if is_replay_port(port):
        try:
            check_replay(port)
        except ValueError as exc:  # RecordingError is a ValueError
            return f"cannot replay {port}: {exc}"
    target = settings.record.file
    if target is not None:
        path = Path(target).expanduser()
        if path.is_dir():
            return f"cannot record to {target}: it is a directory"
        try:  # the recorder creates the directory too; a probe file proves it is writable
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=path.parent):
                pass
        except OSError as exc:
            return f"cannot record to {target}: {exc}"
    return None


def _say(message: str) -> None:
    print(f"stabplat run: {message}", file=sys.stderr)


def _validation_lines(exc: Any, unknown: dict[str, str]) -> list[str]:
    """One line per problem of a pydantic ``ValidationError``, naming the setting.

    An extra input that came from a misspelled variable is named as that variable.
    """
    lines = []
    for err in exc.errors():
        variable = "STABPLAT_" + "__".join(str(p) for p in err["loc"]).upper()
        if err["type"] == "extra_forbidden" and variable in unknown:
            lines.append(unknown[variable])
            continue
        where = ".".join(str(p) for p in err["loc"]) or "settings"
        lines.append(f"invalid setting {where}: {err['msg'].removeprefix('Value error, ')}")
    return lines


def _load(args: argparse.Namespace) -> tuple[Any, list[str]] | None:
    """The settings and the warnings to log, or ``None`` after saying why they are unusable."""
    from pydantic import ValidationError

    from gateway.settings import environment_problems, load_settings

    try:
        overrides = cli_overrides(args)
    except ValueError as exc:  # --http that is not HOST:PORT
        _say(str(exc))
        return None
    errors, unknown = environment_problems()
    for line in errors:
        _say(line)
    if errors:
        return None
    try:
        settings = load_settings(overrides, require_config_file=True)
    except ValidationError as exc:
        for line in _validation_lines(exc, unknown):
            _say(line)
        return None
    except ValueError as exc:  # the config file: missing, a directory, not TOML, too deep
        _say(str(exc))
        return None
    return settings, list(unknown.values())


def _clean(text: str) -> str:
    """An error message on one line, without the Rust source locations Zenoh appends."""
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", text)
    return " ".join(text.split())


def _bind_problem(what: str, family_type: int, host: str, port: int, hint: str = "") -> str | None:
    """Whether ``host:port`` can be bound now (a probe; the real bind comes later)."""
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=family_type)
    except OSError as exc:
        return f"{what} cannot listen on {host}:{port}: {exc.strerror or exc}"
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            return f"{what} cannot listen on {host}:{port}: {exc.strerror or exc}{hint}"
    return None


def _network_problem(settings: Any) -> str | None:
    """Why REST or Zenoh cannot start as configured (port in use, config Zenoh refuses)."""
    import socket

    http = settings.http
    problem = _bind_problem(
        "REST", socket.SOCK_STREAM, http.host, http.port, " (another gateway running? --http)"
    )
    if problem:
        return problem
    from gateway.zenoh_bridge import zenoh_config

    try:
        zenoh_config(settings.zenoh)
    except Exception as exc:  # zenoh.ZError: the message is all we have
        return f"Zenoh configuration refused: {_clean(str(exc))}"
    z = settings.zenoh
    if z.mode == "client" or (z.config_file is not None and "listen" not in z.model_fields_set):
        return None  # a client listens nowhere; a config file's endpoints are its own
    for endpoint in z.listen:
        proto, _, address = endpoint.partition("/")
        kinds = {"tcp": socket.SOCK_STREAM, "udp": socket.SOCK_DGRAM}
        host, _, port = address.partition("?")[0].rpartition(":")
        if proto in kinds and port.isdigit():
            problem = _bind_problem(
                "Zenoh",
                kinds[proto],
                host.strip("[]"),
                int(port),
                " (another gateway or zenohd running? --zenoh-listen)",
            )
            if problem:
                return problem
    return None


class _OneLineStartupErrors(logging.Filter):
    """uvicorn logs a failed start-up (lifespan) as a traceback; say it in one line instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, asyncio.CancelledError) or "CancelledError" in str(record.msg):
            record.msg, record.args = "stopped during start-up", ()
            record.exc_info, record.exc_text, record.levelno = None, None, logging.INFO
            record.levelname = "INFO"
        elif exc is not None:
            record.msg, record.args = "the gateway could not start: %s", (_clean(str(exc)),)
            record.exc_info, record.exc_text = None, None
        elif isinstance(record.msg, str) and "Traceback (most recent call last)" in record.msg:
            last = [line for line in record.msg.strip().splitlines() if line.strip()][-1]
            record.msg, record.args = "the gateway could not start: %s", (_clean(last),)
        return True


def _server_class() -> type[Any]:
    import uvicorn

    class StoppingServer(uvicorn.Server):
        """uvicorn's server, stopping on SIGINT or SIGTERM with status 0 and within a bound.

        uvicorn re-raises a caught signal once it has shut down (so the process ends "killed
        by SIGTERM", and a second Ctrl-C ends in a KeyboardInterrupt traceback). A requested
        stop is a success here: the signal is not re-raised, later signals are ignored (the
        shutdown must still close the port), and a watchdog ends the process if it hangs.
        """

        stop_within_s = STOP_WITHIN_S

        def __init__(self, config: uvicorn.Config) -> None:
            super().__init__(config)
            self.stop_signals = 0

        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:
            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    # Not restored afterwards: a late signal during the interpreter's own
                    # shutdown must not raise KeyboardInterrupt into it.
                    signal.signal(sig, self.handle_exit)
            yield

        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            self.stop_signals += 1
            if self.stop_signals > 1:
                # Already stopping, within the watchdog's bound. uvicorn's force_exit would skip
                # the lifespan's shutdown, leaving the port and the Zenoh session unclosed, and
                # a second signal is common: make forwards its SIGTERM to the child it runs.
                return
            self.should_exit = True
            logging.getLogger("gateway").info(
                "%s: stopping (at most %.1f s)", signal.Signals(sig).name, self.stop_within_s
            )
            threading.Thread(target=self._watchdog, name="stabplat-stop", daemon=True).start()

        def _watchdog(self) -> None:
            time.sleep(self.stop_within_s)
            logging.getLogger("gateway").warning(
                "the shutdown did not finish within %.1f s; exiting without waiting for it",
                self.stop_within_s,
            )
            _exit_now(0)

    return StoppingServer


def run(args: argparse.Namespace) -> int:
    # Settings first, before any heavy import: a mistake is reported at once, in one line.
    loaded = _load(args)
    if loaded is None:
        return 2
    settings, warnings = loaded
    problem = _source_problem(settings)
    if problem:
        _say(problem)
        return 2
    try:
        sinks = _viz_sinks(args)
    except (RuntimeError, ValueError) as exc:
        _say(str(exc))
        return 2
    logging.basicConfig(
        level=settings.log_level,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    log = logging.getLogger("gateway")
    for line in warnings:
        log.warning("%s", line)
    problem = _network_problem(settings)
    if problem:
        _say(problem)
        return 2
    from gateway.security import SecurityConfigError, check, uvicorn_tls

    try:
        for warning in check(settings):
            log.warning("SECURITY: %s", warning)
    except SecurityConfigError as exc:
        _say(f"refusing to start: {exc}")
        return 2
    sec = settings.security
    if sec.mode != "open":
        log.info(
            "security %s: operators %s, readers %s, gateway %s (docs/security.md)",
            sec.mode,
            ", ".join(sec.operators),
            ", ".join(sec.readers),
            sec.gateway_subject,
        )

    # First start: the kernel-cache children begin compiling now, on the core that importing
    # the REST server leaves idle; the starter thread waits for them (gateway.kernel_cache).
    from gateway.kernel_cache import start_early

    start_early(settings, lambda: _lever_arm(settings))

    import uvicorn

    from gateway.api import create_app

    path = settings.config_file
    if path.is_file():
        log.info("settings from %s (and the environment and flags)", path.resolve())
    else:
        log.info(
            "no config file at %s: defaults, the environment and flags (PATCH /config creates it)",
            path.resolve(),
        )
    # The reader, publisher and sender threads share the GIL; a 1 ms switch interval (5 ms by
    # default) bounds how long a just-woken publisher waits behind the estimator.
    sys.setswitchinterval(0.001)
    servers: list[uvicorn.Server] = []

    def start_failed(exc: BaseException) -> None:  # the gateway is built after REST is up
        for server in servers:
            server.should_exit = True

    app = create_app(settings, on_start_failed=start_failed, sinks=sinks)
    host, port = settings.http.host, settings.http.port
    shown = f"[{host}]" if ":" in host else host
    tls = uvicorn_tls(settings)
    log.info(
        "REST on %s://%s:%d (OpenAPI at /docs)%s; source %s; device %s",
        "https" if tls else "http",
        shown,
        port,
        ", token required for changes" if settings.http.token else "",
        settings.serial.port or "built-in simulator",
        settings.device_name,
    )
    if settings.record.file is not None:
        log.info("recording the raw bytes to %s", settings.record.file)
    if settings.log_level != "DEBUG":
        logging.getLogger("uvicorn.error").addFilter(_OneLineStartupErrors())
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level=settings.log_level.lower(),
        **tls,
        access_log=bool(getattr(args, "access_log", False)),
        # Requests still open when a stop is requested (a command retrying on a down link)
        # get this long; then they are cancelled, so the whole stop stays within STOP_WITHIN_S.
        timeout_graceful_shutdown=GRACEFUL_S,
    )
    server = _server_class()(config)
    servers.append(server)
    server.run()  # the lifespan opens and closes the gateway
    startup = app.state.startup
    if startup is not None and startup.error is not None:
        _say(f"the gateway did not start: {startup.error}")
        _exit_now(1)
    # Not started and not asked to stop: the start-up failed (uvicorn said why, in one line).
    _exit_now(0 if server.started or server.stop_signals else 1)
    return 0  # not reached


def _lever_arm(settings: GatewaySettings) -> tuple[float, float, float]:
    """The calibration's lever arm, m (the estimator's kernels are compiled with it)."""
    from gateway.service import make_calibration

    x, y, z = (float(v) for v in make_calibration(settings).lever_arm_m)
    return x, y, z


def _exit_now(status: int) -> None:
    """End the process now: the lifespan has closed the port, the Zenoh session, the recorder.

    Tearing down the interpreter's modules (numba, LLVM, scipy, zenoh) takes seconds on a busy
    machine and does nothing useful here, so a requested stop would overrun its bound.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)
