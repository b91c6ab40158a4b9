"""`stabplat eval --recordings`: trial folders (gzipped too) scored against their truth, the plot
and the markdown section; and `stabplat eval` naming the peers that are not installed."""
from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from estimator import quaternion as quat
from estimator.integration import integrate_per_sample
from evaluation.cli import INSTALL_PEERS
from gateway.cli import main

RATE_HZ = 100.0


def _write_trial(folder: Path, seconds: float, gz: bool, seed: int) -> None:
    """A triad turning slowly after 3 s at rest, truth with a NaN stretch and a movement
    column; written as sensors.csv[.gz] and truth.csv[.gz]."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    rate = np.zeros((n, 3))
    rate[:, 0] = 0.3 * np.sin(2 * np.pi * 0.2 * t) * (t > 3.0)
    rate[:, 2] = 0.2 * (t > 3.0)
    q = integrate_per_sample(quat.IDENTITY, rate, np.full(n, 1.0 / RATE_HZ))
    f = np.einsum("nji,j->ni", quat.to_matrix(q), [0.0, 0.0, 9.80665])
    gyro = rate + rng.normal(0.0, 1e-3, (n, 3))
    acc = f + rng.normal(0.0, 0.02, (n, 3))
    sensors = "t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n" + "".join(
        ",".join(f"{v:.9g}" for v in row) + "\n" for row in np.column_stack([t, gyro, acc]))
    qt = q.copy()
    qt[500:530] = np.nan  # markers lost while moving
    movement = (t > 3.0).astype(float)
    truth = "t,qw,qx,qy,qz,movement\n" + "".join(
        ",".join(f"{v:.9g}" for v in row) + "\n" for row in np.column_stack([t, qt, movement]))
    for name, text in (("sensors.csv", sensors), ("truth.csv", truth)):
        if gz:
            with gzip.open(folder / f"{name}.gz", "wt", encoding="utf-8") as fh:
                fh.write(text)
        else:
            (folder / name).write_text(text, encoding="utf-8")


def test_recordings_are_scored_per_trial_with_plot_and_markdown(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "recs"
    _write_trial(root / "01_plain", 12.0, gz=False, seed=1)
    _write_trial(root / "group" / "02_gz", 12.0, gz=True, seed=2)
    (root / "not_a_trial").mkdir()
    plots = tmp_path / "plots"
    doc = tmp_path / "accuracy.md"
    doc.write_text("# Accuracy on the simulator\n\nkept\n", encoding="utf-8")
    argv = ["eval", "--recordings", str(root), "--methods", "stabplat,gyro,vqf",
            "--plot", str(plots), "--markdown", "--output", str(doc)]
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {ln.split()[0]: ln.split()[1:] for ln in out if ln.strip()}
    assert rows["trial"] == ["stabplat", "gyro", "vqf"]
    assert set(rows) >= {"01_plain", "02_gz", "mean"}
    ours = float(rows["01_plain"][0])
    assert 0.0 < ours < 1.0  # a clean, slow trial: well levelled
    assert {p.name for p in plots.iterdir()} == {"01_plain.png", "02_gz.png"}
    assert (plots / "01_plain.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("# Accuracy on the simulator\n\nkept\n")
    assert "# Accuracy on real recordings" in text and "| 02_gz |" in text
    # run again: the section is replaced, not appended
    assert main([*argv, "--json"]) == 0
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert [d["trial"] for d in lines] == ["01_plain", "02_gz"]
    assert lines[0]["scored"] == 899 - 30  # movement samples (t > 3 s) with finite truth
    assert doc.read_text(encoding="utf-8").count("# Accuracy on real recordings") == 1


def test_recordings_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    assert main(["eval", "--recordings", str(tmp_path)]) == 2
    assert "no trial folder" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "sensors.csv").write_text("t,gyro_x\n0,0\n")
    (tmp_path / "bad" / "truth.csv").write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n")
    assert main(["eval", "--recordings", str(tmp_path), "--methods", "gyro"]) == 2
    assert "missing column" in capsys.readouterr().err


def test_eval_without_the_compare_extra_names_the_missing_peers(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """With the peers' packages unimportable (as without `.[compare]`), `eval` still runs ours,
    and says which peers it left out and the one command that installs them."""
    for module in ("vqf", "imufusion", "ahrs"):
        monkeypatch.setitem(sys.modules, module, None)  # import fails, find_spec is None
    assert main(["eval", "--scenario", "static", "--duration", "2", "--rate", "500",
                 "--json"]) == 0
    captured = capsys.readouterr()
    methods = [s["method"] for s in json.loads(captured.out.splitlines()[0])["scores"]]
    assert methods == ["stabplat", "paper", "gyro"]
    err = captured.err
    for peer in ("vqf", "fusion", "madgwick", "mahony", "ekf"):
        assert peer in err
    assert INSTALL_PEERS in err and "stabplat[compare]" in INSTALL_PEERS
    # asked for by name, a missing peer is an error with the same remedy
    assert main(["eval", "--scenario", "static", "--duration", "1", "--methods", "vqf"]) == 2
    assert INSTALL_PEERS in capsys.readouterr().err


@pytest.mark.parametrize("flag", ["--output", "--results", "--plot"])
def test_an_unwritable_output_is_refused_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str
) -> None:
    """A 15-minute scenario would take minutes: an output that cannot be written is said first."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    argv = ["eval", "--scenario", "static", "--duration", "900", "--methods", "gyro",
            flag, str(blocker / "out")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "a_file" in err and "stabplat eval: error:" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_the_simulator_tables_keep_the_files_other_sections(tmp_path: Path) -> None:
    # `eval --all --markdown --output` and `--report-only` rewrite only their own section:
    # the hand-written pointing section and the real recordings' one stay as they were
    from evaluation.cli import _write_simulated

    doc = tmp_path / "accuracy.md"
    doc.write_text(
        "# Accuracy on the simulator\n\nold tables\n\n## static\n\nold\n\n"
        "# Pointing on the simulator\n\nhand-written\n\n"
        "# Accuracy on real recordings\n\nreal\n",
        encoding="utf-8",
    )
    _write_simulated(doc, "# Accuracy on the simulator\n\nnew tables\n")
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("# Accuracy on the simulator\n\nnew tables\n")
    assert "old" not in text
    assert "# Pointing on the simulator\n\nhand-written\n" in text
    assert text.endswith("# Accuracy on real recordings\n\nreal\n")
    _write_simulated(tmp_path / "new.md", "# Accuracy on the simulator\n\nx\n")
    assert (tmp_path / "new.md").read_text(encoding="utf-8") == "# Accuracy on the simulator\n\nx\n"
