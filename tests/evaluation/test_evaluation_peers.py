"""The peers' conventions as we feed them (scalar first, sensor → ENU) and the calibration."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from estimator import quaternion as quat
from estimator.tilt import tilt_angle
from evaluation.peers import align_heading, available_peers, run_peer

PEER_TILT_TOL_DEG = 0.05


@pytest.mark.parametrize("name", available_peers())
def test_peer_convention_on_a_tilted_turning_body(name: str) -> None:
    rate = 200.0
    n = 2000
    w = np.tile([0.0, 0.0, 0.3], (n, 1))  # a slow turn about the platform Z axis
    q0 = quat.from_euler(np.radians([8.0, -5.0, 0.0]))
    from estimator.integration import integrate_per_sample

    truth = integrate_per_sample(q0, w, 1.0 / rate)
    acc = quat.rotate(quat.conjugate(truth), [0.0, 0.0, 9.80665])
    t = np.arange(1, n + 1) / rate
    res = run_peer(name, t, w, acc, rate, python_rate_hz=rate)
    idx = np.searchsorted(t, res.t)
    k = len(res.t) - 1
    tilt = np.degrees(tilt_angle(res.q[k], truth[idx[k]]))
    assert tilt < PEER_TILT_TOL_DEG
    aligned = align_heading(res.q, len(res.t) // 2, truth[idx[len(res.t) // 2]])
    # same sense of rotation: after aligning once, the heading stays aligned
    assert np.degrees(quat.angle_between(aligned[k], truth[idx[k]])) < 0.5


def test_calibration_defaults_agree_with_the_simulator(sim_run: Any) -> None:
    import estimator
    from estimator.filters import SensorModel
    from protocol.calibration import DEFAULT_LEVER_ARM_M, Calibration
    from simulator.models import AccelerometerModel, GyroModel

    assert estimator.Calibration is Calibration
    assert estimator.DEFAULT_LEVER_ARM_M == DEFAULT_LEVER_ARM_M
    run = sim_run("static", 1.0, 1, 500.0)
    assert tuple(run.meta["lever_arm_m"]) == tuple(DEFAULT_LEVER_ARM_M)
    cal = Calibration.nominal()
    # mid-scale codes are zero rate and zero acceleration
    assert np.allclose(cal.gyro_si(np.full((1, 3), 2047.5)), 0.0)
    assert np.allclose(cal.acc_si(np.full((1, 6), 2047.5)), 0.0)
    # our noise model is the simulator's datasheet: ARW, bias, ADC step
    m, g, a = SensorModel(), GyroModel(), AccelerometerModel()
    assert m.gyro_noise == pytest.approx(np.radians(g.noise_density_dps_rthz))
    assert m.gyro_gm_tau_s == pytest.approx(g.bias_correlation_s)
    assert m.gyro_gm_sigma == pytest.approx(g.gm_sigma_rad_s(), rel=0.02)
    assert m.gyro_bias_sigma >= np.radians(g.bias_sigma_dps)
    step_gyro = float(cal.gyro_si(np.full((1, 3), 2048.5))[0, 0])
    assert m.gyro_sample_noise == pytest.approx(step_gyro, rel=0.1)  # ~1 LSB rms
    step_acc = float(cal.acc_si(np.full((1, 6), 2048.5))[0, 0])
    assert m.acc_sample_noise == pytest.approx(step_acc, rel=0.1)
    assert m.acc_noise == pytest.approx(a.noise_density_ug_rthz * 1e-6 * 9.80665)
