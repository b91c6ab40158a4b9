"""`stabplat estimate` as a new user meets it: errors that point at the bad value, an unusable
``--output`` refused before any work, a progress bar only on a terminal."""

from __future__ import annotations

from pathlib import Path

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
