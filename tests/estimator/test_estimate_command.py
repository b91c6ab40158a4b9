"""`stabplat estimate` as a new user meets it: errors that point at the bad value, an unusable
``--output`` refused before any work, a progress bar only on a terminal."""

from __future__ import annotations

import fcntl
import io
import os
import struct
import sys
import termios
import threading
from pathlib import Path
from typing import Any

import pytest

from gateway.cli import main

TRIAD = "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z"


def _rows(n: int, rate: float = 5000.0) -> list[str]:
    return [f"{i / rate:.7f},0.001000000,-0.002000000,0.000500000,0.1000000,-0.0500000,9.8066500"
            for i in range(n)]


def _csv(path: Path, rows: list[str]) -> Path:
    path.write_text(TRIAD + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize(("column", "text"), [("gyro_x", "nan"), ("acc_z", "-inf"),
                                               ("t", "inf")])
def test_a_non_finite_value_is_reported_with_its_line_column_and_text(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], column: str, text: str
) -> None:
    rows = _rows(900)
    fields = rows[798].split(",")
    fields[TRIAD.split(",").index(column)] = text
    rows[798] = ",".join(fields)  # file line 800 (the header is line 1); t = 0.1594000
    src = _csv(tmp_path / "s.csv", rows)
    assert main(["estimate", "--input", str(src), "--output", str(tmp_path / "e.csv")]) == 2
    err = capsys.readouterr().err
    assert f"line 800: column {column} is not finite ({text})" in err, err
    assert "0.1594" not in err  # the t value of that line is not the offending one


def test_an_unwritable_output_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each command that writes files checks its output first: here the input is malformed
    too (estimate) or the run would be long (sim, 600 s), so reaching the work would show."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    bad_input = _csv(tmp_path / "s.csv", [*_rows(3), "0.1,x,0,0,0,0,9.8"])
    assert main(["estimate", "--input", str(bad_input), "--output",
                 str(blocker / "est.csv")]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {blocker / 'est.csv'}: Not a directory" in err, err
    assert "not a number" not in err  # the input was never read
    assert main(["estimate", "--input", str(bad_input), "--output", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["sim", "--duration", "600", "--out", str(blocker / "run"), "--quiet"]) == 2
    assert "a_file" in capsys.readouterr().err
    (tmp_path / "s.toml").write_text("")  # an explicit --config must exist
    assert main(["run", "--record", str(blocker / "r.stabrec"),
                 "--config", str(tmp_path / "s.toml")]) == 2
    assert "cannot record to" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "s.csv", "s.toml"]


def _estimate_with_stderr_on(tmp_path: Path, stream: Any) -> None:
    """Run ``stabplat estimate`` on 0.4 s of samples with ``sys.stderr`` = ``stream``."""
    src = _csv(tmp_path / "s.csv", _rows(2000))
    saved = sys.stderr
    sys.stderr = stream
    try:
        code = main(["estimate", "--input", str(src), "--output", str(tmp_path / "e.csv"),
                     "--method", "gyro"])
    finally:
        sys.stderr = saved
    assert code == 0


def test_progress_bars_on_a_terminal_only(tmp_path: Path) -> None:
    master, slave = os.openpty()  # a real terminal as stderr, read from its master side
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
    chunks: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # the slave side closed
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    with os.fdopen(slave, "w", encoding="utf-8", closefd=False) as tty:
        _estimate_with_stderr_on(tmp_path, tty)
    os.close(slave)
    reader.join(timeout=5)
    os.close(master)
    shown = b"".join(chunks).decode("utf-8", "replace")
    for phase in ("read", "estimate gyro", "write"):
        assert f"{phase}: 100%" in shown, shown
    assert "2.00k/2.00k" in shown

    piped = io.StringIO()  # not a terminal: no bar at all
    _estimate_with_stderr_on(tmp_path, piped)
    assert piped.getvalue() == ""
