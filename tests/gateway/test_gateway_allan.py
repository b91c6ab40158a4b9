"""``stabplat allan`` on a short simulated run: the angle random walk it reads off is the one the
simulator was configured with (docs/simulator.md, "What the ADC does to the noise")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from gateway.cli import main
from simulator.models import GyroModel
from simulator.offline import simulate

DURATION_S = 20.0
TOLERANCE = 0.20  # the bound; 20 s of data leaves about 5 % scatter per axis
# The ADC adds 0.0043 °/√s of white noise at 5 kHz (docs/simulator.md): the total the host sees
ADC_ARW_DEG_RT_S = 0.0043


@pytest.fixture(scope="module")
def sensors_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Disarmed: with the servo loop closed the platform cancels part of the measured noise and
    # the Allan curve falls faster than τ^-½ beyond about 0.1 s.
    run = simulate("static", DURATION_S, seed=4, mode="disarmed")
    out = run.write(tmp_path_factory.mktemp("allan"))
    return out / "sensors.csv"


def test_allan_reads_off_the_configured_angle_random_walk(
    sensors_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plot = sensors_csv.with_name("allan-plot.png")
    assert main(["allan", str(sensors_csv), "--plot", str(plot), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    configured = GyroModel().noise_density_dps_rthz  # °/s/√Hz = °/√s
    total = math.hypot(configured, ADC_ARW_DEG_RT_S)
    for axis in "xyz":
        arw = report["sensors"][f"gyro_{axis}"]["arw_deg_rt_s"]
        assert abs(arw / configured - 1.0) < TOLERANCE, (axis, arw, configured)
        assert abs(arw / total - 1.0) < TOLERANCE, (axis, arw, total)
    assert report["rate_hz"] == pytest.approx(5000.0)
    for name in ("acc_xp", "acc_xn", "acc_yp", "acc_yn", "acc_zp", "acc_zn"):
        assert report["sensors"][name]["vrw_m_s_rt_h"] > 0


def test_allan_refuses_a_file_that_is_too_short(tmp_path: Path) -> None:
    csv = tmp_path / "sensors.csv"
    csv.write_text("t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z\n0,0,0,0,0,0,9.8\n1,0,0,0,0,0,9.8\n")
    assert main(["allan", str(csv)]) == 2
