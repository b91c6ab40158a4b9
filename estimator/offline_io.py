"""Files and feedback of the offline commands (``stabplat sim``, ``estimate``, ``eval``).

- The one number format of every CSV stabplat writes (sensors.csv, truth.csv, est.csv;
  docs/formats.md, "Common rules"): fixed-point decimals with a fixed number of digits after
  the point per column (chosen for the column's unit and resolution), never an exponent, never
  ``-0``. Writers give the digits per column; :func:`write_csv` formats chunks with a jitted
  formatter (a 15-minute 5 kHz run is 4.5 M rows).
- :func:`output_problem`: whether an output file can be written, asked before any work.
- :func:`progress_bar`: the tqdm bar every offline command shows, on stderr, only when stderr
  is a terminal.

It lives below the simulator (which imports it) and must never import the simulator, the
gateway or anything that opens a port.
"""
from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["MAX_SCALED", "format_fixed", "output_problem", "progress_bar", "write_csv"]

FloatArray = npt.NDArray[np.float64]
# |value| * 10**decimals must stay below this: the formatter's integer holds 15 digits
MAX_SCALED = 1e15
_CHUNK = 100_000


@njit(cache=True)
def format_fixed(
    values: npt.NDArray[np.float64], decimals: npt.NDArray[np.int64]
) -> npt.NDArray[np.uint8]:
    """Format a (rows, cols) array as CSV text: fixed-point with `decimals[c]` digits after
    the point, comma separated, '\\n' after each row. Returns the bytes as uint8.

    Rounds half away from zero on the scaled value; '-0' never appears. Values must be finite
    and below :data:`MAX_SCALED` after scaling (:func:`write_csv` checks).
    """
    rows, cols = values.shape
    out = np.empty(rows * cols * 26 + rows, dtype=np.uint8)
    digits = np.empty(24, dtype=np.uint8)
    pos = 0
    for r in range(rows):
        for c in range(cols):
            d = decimals[c]
            scaled = values[r, c] * 10.0 ** d
            neg = scaled < 0.0
            m = np.int64(math.floor(abs(scaled) + 0.5))
            if neg and m != 0:
                out[pos] = 45  # '-'
                pos += 1
            nd = 0
            while m > 0 or nd <= d:
                digits[nd] = 48 + m % 10
                m //= 10
                nd += 1
            for i in range(nd - 1, -1, -1):
                out[pos] = digits[i]
                pos += 1
                if i == d and d > 0:
                    out[pos] = 46  # '.'
                    pos += 1
            out[pos] = 44 if c < cols - 1 else 10
            pos += 1
    return out[:pos]


def write_csv(
    path: str | Path,
    columns: Sequence[str],
    parts: Sequence[FloatArray],
    decimals: Sequence[int],
    bar: Any = None,
) -> None:
    """Write ``parts`` side by side ((N,) or (N, k) arrays, N rows in all) under ``columns``
    with ``decimals[c]`` digits after the point in column c; ``bar.update(rows)`` (a tqdm bar)
    after each chunk.

    Raises ``ValueError`` naming the column and row of a value the format cannot hold (not
    finite, or too large for its digits) before that chunk is written.
    """
    dec = np.asarray(decimals, dtype=np.int64)
    if len(dec) != len(columns):
        raise ValueError(f"{len(columns)} columns but {len(dec)} decimals")
    limit: FloatArray = np.asarray(MAX_SCALED / 10.0 ** dec, dtype=np.float64)
    target = Path(path)
    partial = target.with_name(target.name + ".partial")  # a failed write leaves no half file
    try:
        _write_chunks(partial, columns, parts, dec, limit, bar)
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)


def _write_chunks(
    path: Path,
    columns: Sequence[str],
    parts: Sequence[FloatArray],
    dec: npt.NDArray[np.int64],
    limit: FloatArray,
    bar: Any,
) -> None:
    n = len(parts[0])
    with path.open("wb") as fh:
        fh.write((",".join(columns) + "\n").encode())
        for start in range(0, n, _CHUNK):
            stop = min(n, start + _CHUNK)
            chunk = np.ascontiguousarray(np.column_stack([p[start:stop] for p in parts]),
                                         dtype=np.float64)
            if chunk.shape[1] != len(columns):
                raise ValueError(f"{len(columns)} columns but {chunk.shape[1]} values per row")
            ok = np.abs(chunk) < limit  # False for NaN too
            if not ok.all():
                row, col = np.argwhere(~ok)[0]
                raise ValueError(
                    f"row {start + row + 1}, column {columns[col]}: {float(chunk[row, col])!r} "
                    f"cannot be written with {dec[col]} decimals"
                )
            fh.write(format_fixed(chunk, dec).tobytes())
            if bar is not None:
                bar.update(stop - start)


def output_problem(path: str | Path) -> str | None:
    """None if a file can be written at ``path`` (its directory exists and takes a new file),
    else why not, phrased for the user. Creates nothing that stays."""
    target = Path(path)
    if target.is_dir():
        return f"cannot write {path}: it is a directory"
    try:
        with tempfile.TemporaryFile(dir=target.parent):
            pass
    except OSError as exc:
        return f"cannot write {path}: {exc.strerror or exc} ({target.parent})"
    return None


def progress_bar(total: int, desc: str, enabled: bool = True) -> Any:
    """A tqdm bar of ``total`` rows on stderr; None when not ``enabled``. tqdm stays silent
    when stderr is not a terminal (``disable=None``), so logs and pipes get no bar."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="row", unit_scale=True, mininterval=0.5,
                disable=None)
