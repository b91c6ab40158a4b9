"""The estimator's subcommand: ``stabplat estimate``.

``estimate`` runs a method over a sensors.csv or sensors.csv.gz (docs/formats.md) and writes
est.csv. (``stabplat eval``, which needs the simulator and the peers, is ``evaluation.cli``.)
Heavy modules are imported inside the handlers so that ``stabplat --help`` stays instant. Bad
input is reported as one line naming the file line, exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "read_sensors_csv", "read_text", "write_estimate_csv", "OUTPUT_COLUMNS"]

OUTPUT_COLUMNS = (
    "t", "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "azimuth_deg",
    "sigma_roll_deg", "sigma_pitch_deg", "sigma_azimuth_deg", "drift_x", "drift_y", "drift_z",
)
# digits after the point per column (docs/formats.md, "est.csv"): the time as sensors.csv
# writes it, the quaternion and the drift as truth.csv does, degrees to 1e-9 (2e-11 rad)
OUTPUT_DECIMALS = (7, 12, 12, 12, 12, 9, 9, 9, 9, 9, 9, 12, 12, 12)
_GYRO = ("gyro_x", "gyro_y", "gyro_z")
_SIX = ("acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn")
_TRIAD = ("acc_x", "acc_y", "acc_z")


_READ_STEP = 50_000  # rows between progress updates


class _InputFileError(Exception):
    """A problem with an input file, already phrased for the user."""


def read_text(path: str | Path) -> str:
    """The text of ``path``, gunzipped when its name ends in ``.gz`` (every offline reader's
    way in: recordings are often kept compressed). Raises ``OSError`` (``gzip.BadGzipFile``
    included) on a file that cannot be read."""
    p = Path(path)
    if p.suffix == ".gz":
        import gzip

        with gzip.open(p, "rt", encoding="utf-8") as fh:
            return fh.read()
    return p.read_text(encoding="utf-8")


def read_sensors_csv(path: str | Path, progress: bool = False) -> tuple[Any, Any, Any]:
    """Read ``t (N,)``, ``gyro (N, 3)`` and ``acc (N, 6)`` or ``(N, 3)`` from a sensors.csv;
    ``progress``: a bar on a terminal.

    Raises ``ValueError`` with the file line (1-based, header = line 1) of the first problem:
    missing columns, a wrong field count, a value that is not a finite number, time that does
    not increase.
    """
    import numpy as np

    from .offline_io import progress_bar

    p = Path(path)
    try:
        text = read_text(p)
    except OSError as exc:
        raise ValueError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    lines = text.splitlines()
    if not lines:
        raise ValueError(f"{p}: empty file (no header)")
    header = [h.strip() for h in lines[0].split(",")]
    acc_cols = _SIX if all(c in header for c in _SIX) else _TRIAD
    missing = [c for c in ("t", *_GYRO, *acc_cols) if c not in header]
    if missing:
        raise ValueError(
            f"{p} line 1: missing column(s) {', '.join(missing)} (need t, gyro_x..z and "
            "acc_x..z or acc_xp..acc_zn)"
        )
    idx = [header.index(c) for c in ("t", *_GYRO, *acc_cols)]
    rows = [ln for ln in lines[1:]]
    n = len(rows)
    data = np.empty((n, len(idx)))
    width = len(header)
    bar = progress_bar(n, "read", progress)
    try:
        for i, ln in enumerate(rows):
            if bar is not None and i % _READ_STEP == 0:
                bar.update(min(n, i + _READ_STEP) - i)
            fields = ln.split(",")
            if len(fields) != width:
                if not ln.strip() and i == n - 1:
                    data = data[:i]
                    break
                raise ValueError(f"{p} line {i + 2}: {len(fields)} fields, header has {width}")
            try:
                vals = [float(fields[j]) for j in idx]
            except ValueError:
                bad = next(h for h, j in zip(("t", *_GYRO, *acc_cols), idx, strict=True)
                           if not _is_float(fields[j]))
                raise ValueError(f"{p} line {i + 2}: column {bad} is not a number") from None
            if not all(math.isfinite(v) for v in vals):
                bad, j = next((h, j) for h, j, v in zip(("t", *_GYRO, *acc_cols), idx, vals,
                                                         strict=True) if not math.isfinite(v))
                raise ValueError(
                    f"{p} line {i + 2}: column {bad} is not finite ({fields[j].strip()})"
                )
            data[i] = vals
    finally:
        if bar is not None:
            bar.close()
    if len(data) == 0:
        raise ValueError(f"{p}: no samples after the header")
    t = data[:, 0]
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(
            f"{p} line {k + 2}: time {float(t[k])!r} is not after {float(t[k - 1])!r} (unsorted)"
        )
    return t, data[:, 1:4], data[:, 4:]


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def write_estimate_csv(path: str | Path, est: Any, bar: Any = None) -> None:
    """Write an :class:`estimator.Estimate` with :data:`OUTPUT_COLUMNS` in the fixed-point
    format of every stabplat CSV (:data:`OUTPUT_DECIMALS`); ``bar``: a tqdm bar to update."""
    from .offline_io import write_csv

    parts = (est.t, est.q, est.euler_deg, est.sigma_deg, est.drift)
    write_csv(path, OUTPUT_COLUMNS, parts, OUTPUT_DECIMALS, bar)


def _parse_lever(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not three numbers: {text!r}") from None
    if len(vals) != 3 or not all(v > 0 and math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"need three positive lengths L1,L2,L3 in m: {text!r}")
    return vals[0], vals[1], vals[2]


def _estimate(args: argparse.Namespace) -> int:
    from .errors import EstimatorError
    from .offline_io import output_problem, progress_bar

    problem = output_problem(args.output)  # before 47 s of work, not after
    if problem is not None:
        print(f"stabplat estimate: error: {problem}", file=sys.stderr)
        return 2
    show = not args.quiet
    try:
        t, gyro, acc = read_sensors_csv(args.input, progress=show)
    except ValueError as exc:
        print(f"stabplat estimate: error: {exc}", file=sys.stderr)
        return 2
    lever = args.lever_arm
    lat = args.latitude
    meta_path = Path(args.input).with_name("meta.json")
    if meta_path.is_file() and (lever is None or lat is None):
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            lever = lever or tuple(float(v) for v in meta["lever_arm_m"])
            lat = float(meta["latitude_deg"]) if lat is None else lat
        except (ValueError, KeyError, TypeError):
            pass  # a meta.json we cannot use is not an error: the options have defaults
    kw: dict[str, Any] = {"latitude_deg": 0.0 if lat is None else lat}
    if lever is not None:
        kw["lever_arm_m"] = tuple(lever)
    if args.initial_azimuth is not None:
        kw["initial_azimuth_deg"] = args.initial_azimuth
    try:
        est = _estimate_in_chunks(t, gyro, acc, args.method, kw, show)
    except EstimatorError as exc:
        print(f"stabplat estimate: error: {exc}", file=sys.stderr)
        return 2
    bar = progress_bar(len(est), "write", show)
    try:
        write_estimate_csv(args.output, est, bar)
    except (OSError, ValueError) as exc:
        print(f"stabplat estimate: error: cannot write {args.output}: {exc}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    return 0


_ESTIMATE_CHUNK = 50_000  # samples per update call: a progress step of ~10 s at 5 kHz


def _estimate_in_chunks(
    t: Any, gyro: Any, acc: Any, method: str, kw: dict[str, Any], progress: bool
) -> Any:
    """:func:`estimator.estimate_offline` fed in chunks, so that a bar can follow it (the
    streaming estimator gives the same estimate for any chunking, the first chunk filling a
    filter block; tests/estimator/test_estimator_streaming.py). The same chunks with or
    without the bar, so the output does not depend on the terminal."""
    import numpy as np

    from .api import make_estimator
    from .core import Estimate
    from .offline_io import progress_bar

    steps = np.diff(t)  # the rate estimate_offline assumes: the median step
    rate_hz = float(1.0 / np.median(steps)) if len(steps) and np.median(steps) > 0 else 100.0
    est = make_estimator(method, rate_hz=rate_hz, **kw)
    size = max(_ESTIMATE_CHUNK, est.block)
    bar = progress_bar(len(t), f"estimate {method}", progress)
    parts = []
    try:
        for start in range(0, len(t), size):
            stop = min(len(t), start + size)
            parts.append(est.update(t[start:stop], gyro[start:stop], acc[start:stop]))
            if bar is not None:
                bar.update(stop - start)
    finally:
        if bar is not None:
            bar.close()
    return Estimate.concatenate(parts)


def register(subparsers: Any) -> None:
    """Add ``estimate`` to the ``stabplat`` parser."""
    p = subparsers.add_parser(
        "estimate",
        help="estimate attitude and gyro drift from a sensors.csv",
        description="Run an estimator over a sensors.csv (docs/formats.md) and write est.csv.",
    )
    p.add_argument("--input", required=True, help="sensors.csv (triad or six accelerometers)")
    p.add_argument("--output", required=True, help="est.csv to write")
    p.add_argument("--method", default="stabplat", choices=("stabplat", "paper", "gyro"))
    p.add_argument("--lever-arm", type=_parse_lever, default=None, metavar="L1,L2,L3",
                   help="accelerometer lever arms in m (default: meta.json, else nominal)")
    p.add_argument("--latitude", type=float, default=None, metavar="DEG",
                   help="latitude for the Earth rate (default: meta.json, else 0)")
    p.add_argument("--initial-azimuth", type=float, default=None, metavar="DEG",
                   help="azimuth at the first sample (default 0)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=_estimate)
