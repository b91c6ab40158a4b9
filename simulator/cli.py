"""`stabplat sim`: offline runs to CSV files, or the emulated board live on a pty or TCP port.

Heavy modules (numpy, numba, the simulator itself) are imported inside the handler, so
`stabplat --help` stays instant.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        value = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be a number, got {port!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {value}")
    return host, value


def _param(text: str) -> tuple[str, Any]:
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        parsed: Any = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        parsed = value  # a bare word, e.g. mode=neutral
    return name, parsed


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


# The board's 1 MHz tick is the finest sample period there is (docs/protocol.md §11).
_MAX_RATE_HZ = 1_000_000.0


def _rate(text: str) -> float:
    value = _positive(text)
    if value > _MAX_RATE_HZ:
        raise argparse.ArgumentTypeError(f"must be at most {_MAX_RATE_HZ:.0f} Hz, got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _batch(text: str) -> int:
    from protocol import PARAM_SPECS, Param

    spec = PARAM_SPECS[Param.BATCH_SIZE]
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not spec.accepts(value):
        raise argparse.ArgumentTypeError(
            f"must be in {spec.minimum:.0f}..{spec.maximum:.0f}, got {value}"
        )
    return value


def _output_dir(path: str) -> str | None:
    """Create `path` if needed; None if it is a writable directory, else why not."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        return f"--out {path} exists and is not a directory"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the output directory {path}: {exc.strerror or exc}"
    if not os.access(out, os.W_OK | os.X_OK):
        return f"the output directory {path} is not writable"
    return None


def register(subparsers: Any) -> None:
    """Add `sim` to the `stabplat` parser."""
    parser = subparsers.add_parser(
        "sim",
        help="run the board simulator (offline to CSV, or live on a pty / TCP port)",
        description=(
            "Offline: stabplat sim --scenario NAME --duration S --seed N [--rate HZ] --out DIR "
            "writes sensors.csv, truth.csv and meta.json (docs/formats.md). Live: --pty prints "
            "a pseudo-terminal path any serial program can open; --tcp HOST:PORT serves the "
            "board to pyserial's socket:// URL. Scenarios: static, ship, vehicle, turntable, "
            "slew."
        ),
    )
    parser.add_argument("--scenario", default="static", help="scenario name (default static)")
    parser.add_argument("--duration", type=_positive, help="simulated seconds (offline)")
    parser.add_argument("--seed", type=_seed, default=0, help="random seed, >= 0 (default 0)")
    parser.add_argument(
        "--rate", type=_rate, default=5000.0, help="sample rate, Hz (default 5000)"
    )
    parser.add_argument("--out", help="output directory (offline)")
    parser.add_argument(
        "--acc", choices=("six", "triad"), default="six",
        help="accelerometer columns: the six sensors (default) or one centre triad",
    )
    parser.add_argument(
        "--param", "-p", action="append", type=_param, default=[], metavar="NAME=VALUE",
        help="scenario parameter override, e.g. -p sea_state=5 (repeatable)",
    )
    parser.add_argument(
        "--batch", type=_batch, default=10, help="live: samples per frame, 1..32 (default 10)"
    )
    live = parser.add_mutually_exclusive_group()
    live.add_argument("--pty", action="store_true", help="serve the board on a pty (live)")
    live.add_argument("--tcp", type=_host_port, metavar="HOST:PORT", help="serve on TCP (live)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    params = dict(args.param)
    if args.pty or args.tcp:
        if args.out or args.duration:
            print("stabplat sim: --out/--duration are for offline runs, not --pty/--tcp",
                  file=sys.stderr)
            return 2
        return _live(args, params)
    if args.duration is None or args.out is None:
        print("stabplat sim: an offline run needs --duration S and --out DIR "
              "(or use --pty / --tcp for a live board)", file=sys.stderr)
        return 2
    from simulator.errors import SimulatorError
    from simulator.offline import simulate
    from simulator.scenarios import make_scenario

    # Fail on a bad scenario or an unusable --out now, not after a long run.
    try:
        make_scenario(args.scenario, **params)
    except SimulatorError as exc:
        print(f"stabplat sim: {exc}", file=sys.stderr)
        return 2
    problem = _output_dir(args.out)
    if problem is not None:
        print(f"stabplat sim: {problem}", file=sys.stderr)
        return 2
    try:
        run = simulate(
            args.scenario, args.duration, args.seed, rate_hz=args.rate,
            progress=not args.quiet, **params,
        )
    except SimulatorError as exc:
        print(f"stabplat sim: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"stabplat sim: {args.duration:g} s at {args.rate:g} Hz does not fit in memory; "
              "use a shorter --duration", file=sys.stderr)
        return 2
    try:
        out = run.write(args.out, acc=args.acc, progress=not args.quiet)
    except OSError as exc:
        print(f"stabplat sim: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {len(run)} samples to {out}/sensors.csv, truth.csv, meta.json")
    return 0


def _live(args: argparse.Namespace, params: dict[str, Any]) -> int:
    from protocol import PARAM_SPECS, Param

    spec = PARAM_SPECS[Param.SAMPLE_RATE_HZ]
    if not spec.minimum <= args.rate <= spec.maximum:
        print(f"stabplat sim: a live board samples at {spec.minimum:.0f}..{spec.maximum:.0f} Hz "
              f"(SAMPLE_RATE_HZ), got --rate {args.rate:g}", file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM (docker stop) end the serving loop by a handler, not by a
    # KeyboardInterrupt that may land anywhere; installing it also undoes a SIGINT that was
    # ignored when this process started (an ignored signal is inherited across exec).
    stop = threading.Event()
    previous = _on_stop_signals(stop)
    try:
        return _serve(args, params, stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _on_stop_signals(stop: threading.Event) -> dict[int, Any]:
    """Make SIGINT and SIGTERM set ``stop``; returns the handlers they had (none off the
    main thread, where signals cannot be handled)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous: dict[int, Any] = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, lambda *_: stop.set())
    return previous


def _serve(args: argparse.Namespace, params: dict[str, Any], stop: threading.Event) -> int:
    from simulator.board import Board
    from simulator.errors import SimulatorError
    from simulator.transports import PtyServer, TcpServer

    try:
        board = Board(args.scenario, seed=args.seed, rate_hz=args.rate, batch=args.batch,
                      **params)
        server: PtyServer | TcpServer
        if args.pty:
            server = PtyServer(board)
            print(server.path, flush=True)
        else:
            host, port = args.tcp
            server = TcpServer(board, host=host, port=port)
            print(f"socket://{server.host}:{server.port}", flush=True)
    except (SimulatorError, ValueError) as exc:
        print(f"stabplat sim: {exc}", file=sys.stderr)
        return 2
    with server, contextlib.suppress(KeyboardInterrupt):
        while not stop.wait(0.2):
            pass
    return 0
