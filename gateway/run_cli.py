"""``stabplat run``: the gateway service (serial, simulator or a recording in; Zenoh and REST out).

Flags map onto the one settings model (gateway.settings) as the highest-precedence source;
the rest comes from ``STABPLAT_*`` variables, the TOML file and defaults. uvicorn runs the
REST app, whose lifespan opens and closes everything; Ctrl-C and SIGTERM stop it cleanly.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

__all__ = ["register", "cli_overrides", "run"]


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
        help="serial port, pyserial URL (socket://host:port), or replay:FILE[?speed=X] to play "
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
        "--record",
        metavar="FILE",
        help="record the raw bytes received to FILE (replay with --port replay:FILE)",
    )
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING, ...")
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


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from gateway.api import create_app
    from gateway.settings import load_settings

    try:
        settings = load_settings(cli_overrides(args))
    except (ValidationError, ValueError) as exc:
        print(f"stabplat run: invalid settings:\n{exc}")
        return 2
    problem = _source_problem(settings)
    if problem:
        print(f"stabplat run: {problem}")
        return 2
    try:
        sinks = _viz_sinks(args)
    except (RuntimeError, ValueError) as exc:
        print(f"stabplat run: {exc}")
        return 2
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    log = logging.getLogger("gateway")
    # The reader, publisher and sender threads share the GIL; a 1 ms switch interval (5 ms by
    # default) bounds how long a just-woken publisher waits behind the estimator.
    sys.setswitchinterval(0.001)
    app = create_app(settings, sinks=sinks)
    host, port = settings.http.host, settings.http.port
    shown = f"[{host}]" if ":" in host else host
    log.info(
        "REST on http://%s:%d (OpenAPI at /docs)%s; source %s; device %s",
        shown,
        port,
        ", token required for changes" if settings.http.token else "",
        settings.serial.port or "built-in simulator",
        settings.device_name,
    )
    if settings.record.file is not None:
        log.info("recording the raw bytes to %s", settings.record.file)
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level=settings.log_level.lower(),
        timeout_graceful_shutdown=2,  # GET /live streams never end by themselves
    )
    server = uvicorn.Server(config)
    server.run()  # installs SIGINT/SIGTERM handlers; the lifespan closes the gateway
    return 0
