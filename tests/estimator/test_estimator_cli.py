"""`stabplat estimate` and `stabplat eval`: output format and clear errors, exit code 2."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from estimator.cli import OUTPUT_COLUMNS, read_sensors_csv
from gateway.cli import main


def _write(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def _triad_rows(n: int = 300, rate: float = 100.0) -> list[str]:
    return [f"{i / rate:.4f},0.001,-0.002,0.0005,0.1,-0.05,9.80665" for i in range(n)]


TRIAD = "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z"


def test_estimate_writes_the_documented_columns(tmp_path: Path, sim_run: Any) -> None:
    run = sim_run("static", 3.0, 1, 500.0)
    run.write(tmp_path)
    out = tmp_path / "est.csv"
    assert main(["estimate", "--input", str(tmp_path / "sensors.csv"), "--output", str(out)]) == 0
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0] == ",".join(OUTPUT_COLUMNS)
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (len(run.t), len(OUTPUT_COLUMNS))
    assert np.allclose(np.linalg.norm(table[:, 1:5], axis=1), 1.0)


def test_estimate_triad_with_options(tmp_path: Path) -> None:
    src = _write(tmp_path / "s.csv", TRIAD, _triad_rows())
    out = tmp_path / "e.csv"
    argv = ["estimate", "--input", str(src), "--output", str(out), "--method", "gyro",
            "--lever-arm", "0.1,0.1,0.1", "--latitude", "45"]
    assert main(argv) == 0
    assert len(out.read_text(encoding="utf-8").splitlines()) == 301


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        ("t,gyro_x,gyro_y,acc_x,acc_y,acc_z", ["0,0,0,0,0,9.8"],
         "line 1: missing column(s) gyro_z"),
        (TRIAD, _triad_rows(5)[:3] + ["0.03,0.001,nan,0,0,0,9.8"],
         "line 5: column gyro_y is not finite"),
        (TRIAD, _triad_rows(5)[:2] + ["0.02,0.001,x,0,0,0,9.8"],
         "line 4: column gyro_y is not a number"),
        (TRIAD, _triad_rows(5)[:3] + ["0.01,0,0,0,0,0,9.8"], "line 5: time 0.01 is not after 0.02"),
        (TRIAD, ["0,0,0"], "line 2: 3 fields, header has 7"),
    ],
)
def test_estimate_rejects_malformed_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], header: str, rows: list[str], message: str
) -> None:
    src = _write(tmp_path / "bad.csv", header, rows)
    code = main(["estimate", "--input", str(src), "--output", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "o.csv").exists()


def test_missing_file_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["estimate", "--input", str(tmp_path / "none.csv"), "--output", "x.csv"])
    assert code == 2
    assert "cannot read" in capsys.readouterr().err


def test_reader_six_accelerometer_columns(tmp_path: Path) -> None:
    header = "t,gyro_x,gyro_y,gyro_z,acc_xp,acc_xn,acc_yp,acc_yn,acc_zp,acc_zn"
    rows = ["0,0,0,0,0,0,0,0,9.8,9.8", "0.001,0,0,0,0,0,0,0,9.8,9.8"]
    src = _write(tmp_path / "six.csv", header, rows)
    t, gyro, acc = read_sensors_csv(src)
    assert acc.shape == (2, 6) and gyro.shape == (2, 3) and t.shape == (2,)


def test_eval_json_and_table(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    assert main(["eval", "--scenario", "static", "--duration", "3", "--rate", "500", "--json"]) == 0
    d = json.loads(capsys.readouterr().out.splitlines()[0])
    methods = [s["method"] for s in d["scores"]]
    assert methods[:3] == ["stabplat", "paper", "gyro"] and "vqf" in methods
    assert main(["eval", "--scenario", "nowhere", "--duration", "1"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_eval_methods_merge_per_method_in_results(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Runs split over ``--methods`` merge into one table row set; resume skips only what is
    stored for every method asked for; unknown names are refused by name."""
    import json

    res = tmp_path / "runs.jsonl"
    common = ["eval", "--scenario", "static", "--duration", "2", "--rate", "500",
              "--results", str(res), "--resume", "--json"]
    assert main([*common, "--methods", "vqf"]) == 0
    assert main([*common, "--methods", "gyro,paper"]) == 0
    capsys.readouterr()
    assert main([*common, "--methods", "paper,vqf"]) == 0  # both stored: nothing runs
    assert capsys.readouterr().out == ""
    assert len(res.read_text().splitlines()) == 2
    md = tmp_path / "acc.md"
    assert main(["eval", "--report-only", "--markdown", "--results", str(res),
                 "--output", str(md)]) == 0
    text = md.read_text()
    tables, pooled = text.split("## 2σ coverage across the scenarios")
    rows = [ln.split("|")[1].strip() for ln in tables.splitlines()
            if ln.startswith("| ") and not ln.startswith(("| method", "| ---"))]
    assert rows == ["paper", "gyro", "vqf"]  # ours first, in METHODS order
    # the pooled section lists our methods that have a σ, not the peers
    pooled_rows = [ln.split("|")[1].strip() for ln in pooled.split("## Reading")[0].splitlines()
                   if ln.startswith("| ") and not ln.startswith(("| method", "| ---"))]
    assert pooled_rows == ["paper", "gyro"]
    assert main([*common, "--methods", "gyro,kalmanish"]) == 2
    assert "kalmanish" in capsys.readouterr().err
    del json


def test_score_coverage_and_normalised_error_of_a_known_error() -> None:
    """A constant roll error of 0.5° against σ = 1° is inside 2σ at every sample and has a
    normalised error of 0.25; the same error against σ = 0.2° is outside everywhere, 6.25."""
    from estimator import quaternion as quat
    from evaluation.simulated import score

    n = 200
    e = np.stack([np.zeros(n), np.radians(np.linspace(-10.0, 10.0, n)),
                  np.radians(np.linspace(0.0, 90.0, n))], axis=1)
    truth = quat.from_euler(e)
    est = quat.from_euler(e + np.radians([0.5, 0.0, 0.0]))
    for sigma, inside, nees in ((1.0, 1.0, 0.25), (0.2, 0.0, 6.25)):
        s = score("stabplat", est, truth, 1.0, n, sigma_deg=np.full((n, 3), sigma))
        assert s.within_2sigma is not None and s.normalised_error is not None
        assert s.within_2sigma[0] == inside and s.within_2sigma[1:] == (1.0, 1.0)
        assert abs(s.normalised_error[0] - nees) < 1e-9
        assert max(s.normalised_error[1:]) < 1e-12
