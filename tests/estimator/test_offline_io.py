"""Every CSV stabplat writes (sensors.csv in both forms, truth.csv, est.csv) has the one number
format of docs/formats.md: fixed-point, the documented decimals per column, no exponent, no
``-0``, and reads back within half a unit of the last digit."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from estimator.cli import OUTPUT_COLUMNS, OUTPUT_DECIMALS
from estimator.offline_io import output_problem, write_csv
from gateway.cli import main

FORMATS = (Path(__file__).parents[2] / "docs" / "formats.md").read_text(encoding="utf-8")
_NUMBER = re.compile(r"-?(0|[1-9][0-9]*)(\.[0-9]+)?")


def _documented(section: str) -> dict[str, int]:
    """Column -> decimals from the table under ``section`` of docs/formats.md."""
    lines = FORMATS[FORMATS.index(section):].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("| column |"))
    out: dict[str, int] = {}
    for row in lines[start + 2:]:
        if not row.startswith("|"):
            break
        cells = [c.strip() for c in row.split("|")[1:-1]]
        for name in re.findall(r"`([a-z_]+)`", cells[0]):
            out[name] = int(cells[-1])
    return out


def _check(path: Path, decimals: dict[str, int], source: np.ndarray) -> None:
    """Every field of ``path`` is fixed-point with its column's decimals, never ``-0``, and
    equal to ``source`` (rows, columns) to within half its last digit."""
    lines = path.read_text(encoding="ascii").split("\n")
    assert lines[-1] == ""  # '\n' after every line, the last one too
    header, rows = lines[0].split(","), lines[1:-1]
    assert set(header) == set(decimals), path.name
    assert len(rows) == len(source)
    digits = [decimals[c] for c in header]
    for r, line in enumerate(rows):
        fields = line.split(",")
        assert len(fields) == len(header)
        for c, text in enumerate(fields):
            assert _NUMBER.fullmatch(text), (path.name, r + 2, header[c], text)
            assert len(text.partition(".")[2]) == digits[c], (path.name, header[c], text)
            assert text.strip("-0.") or not text.startswith("-"), (path.name, text)  # no -0
    table = np.array([[float(x) for x in ln.split(",")] for ln in rows])
    half = 0.5 * 10.0 ** -np.asarray(digits, dtype=float)
    err = np.abs(table - source)
    # rounding is to the nearest; the 1e-15 relative is the float scaling's own error
    assert np.all(err <= half * (1 + 1e-6) + 1e-15 * np.abs(source)), path.name


@pytest.mark.parametrize("acc", ["six", "triad"])
def test_every_writer_uses_the_documented_fixed_point_format(
    tmp_path: Path, sim_run: Any, acc: str
) -> None:
    run = sim_run("ship", 0.4, 3, 1000.0)
    run.write(tmp_path, acc=acc)
    sensors = _documented("## `sensors.csv`")
    if acc == "triad":
        sensors.update({f"acc_{a}": sensors["acc_xp"] for a in "xyz"})
        for name in ("acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn"):
            del sensors[name]
    acc_data = run.acc if acc == "six" else run.acc_center
    _check(tmp_path / "sensors.csv", sensors, np.column_stack([run.t, run.gyro, acc_data]))
    _check(tmp_path / "truth.csv", _documented("## `truth.csv`"),
           np.column_stack([run.t, run.truth_q, run.truth_rate, run.truth_drift]))

    from estimator.cli import read_sensors_csv

    out = tmp_path / "est.csv"
    assert main(["estimate", "--input", str(tmp_path / "sensors.csv"), "--output", str(out),
                 "--quiet"]) == 0
    documented = _documented("## `est.csv`")
    assert documented == dict(zip(OUTPUT_COLUMNS, OUTPUT_DECIMALS, strict=True))
    from estimator import estimate_offline

    t, gyro, accs = read_sensors_csv(tmp_path / "sensors.csv")
    est = estimate_offline(t, gyro, accs, latitude_deg=run.meta["latitude_deg"],
                           lever_arm_m=tuple(run.meta["lever_arm_m"]))
    source = np.column_stack([est.t, est.q, est.euler_deg, est.sigma_deg, est.drift])
    _check(out, documented, source)
    assert f"Header: `{','.join(OUTPUT_COLUMNS)}`" in FORMATS


def test_a_value_the_format_cannot_hold_is_an_error_and_no_file(tmp_path: Path) -> None:
    out = tmp_path / "x.csv"
    good = np.array([0.0, 1.0, 2.0])
    write_csv(out, ["t", "v"], [good, np.array([-1e-12, -0.25, 1.5e-7])], [7, 3])
    assert out.read_text() == "t,v\n0.0000000,0.000\n1.0000000,-0.250\n2.0000000,0.000\n"
    with pytest.raises(ValueError, match="row 2, column v: nan"):
        write_csv(tmp_path / "y.csv", ["t", "v"], [good, np.array([0.0, np.nan, 1.0])], [7, 3])
    with pytest.raises(ValueError, match="row 3, column v"):
        write_csv(tmp_path / "y.csv", ["t", "v"], [good, np.array([0.0, 1.0, 1e13])], [7, 3])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]  # no partial file left


def test_output_problem_names_what_is_wrong(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert output_problem(tmp_path / "est.csv") is None
    assert "is a directory" in str(output_problem(tmp_path))
    assert "Not a directory" in str(output_problem(blocker / "est.csv"))
    assert "No such file or directory" in str(output_problem(tmp_path / "none" / "est.csv"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing left behind
