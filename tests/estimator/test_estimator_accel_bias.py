"""The accelerometer bias is not learnt from a rocking platform whose lever-arm accelerations
move in phase with the rocking (a ship's mast): an oscillation turns the bias by no net
angle, so it cannot tell the bias from a tilt, and learning it there made the tilt drift."""
from __future__ import annotations

import math

import numpy as np
import pytest

from estimator import make_estimator
from estimator import quaternion as quat

G = 9.80665


def _rocking(seconds: float, rate_hz: float, amp_deg: float, period_s: float,
             height_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ideal sensors on a platform rolling ``amp_deg`` sin(2π t / period) about the X axis of
    a point ``height_m`` below it: ``t, gyro, specific force (platform), truth q``."""
    t = np.arange(1, int(seconds * rate_hz) + 1) / rate_hz
    w = 2.0 * math.pi / period_s
    amp = math.radians(amp_deg)
    phi, dphi, ddphi = amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)
    # the platform at R(φ) (0, 0, L): y = −L sin φ, z = L cos φ, differentiated twice
    ay = -height_m * (np.cos(phi) * ddphi - np.sin(phi) * dphi**2)
    az = -height_m * (np.sin(phi) * ddphi + np.cos(phi) * dphi**2)
    f_enu = np.stack([np.zeros_like(t), ay, az + G], axis=1)
    c, s = np.cos(phi), np.sin(phi)
    # platform axes: Rx(φ)ᵀ f
    f_plat = np.stack([f_enu[:, 0], c * f_enu[:, 1] + s * f_enu[:, 2],
                       -s * f_enu[:, 1] + c * f_enu[:, 2]], axis=1)
    gyro = np.stack([dphi, np.zeros_like(t), np.zeros_like(t)], axis=1)
    q = quat.exp_map(np.stack([phi, np.zeros_like(t), np.zeros_like(t)], axis=1))
    return t, gyro, f_plat, q


def test_a_rocking_mast_does_not_teach_an_accelerometer_bias() -> None:
    """±6° of roll every 8 s (4.7 °/s peak: above the rate at which the bias is worth learning
    from a steady turn) 8 m up a mast: lateral acceleration in phase with the roll, which,
    averaged against the rocking, looks like a bias. The sensors have none. Released on each
    block's own turn rate (``bias_turn_window_s=0``, the rule before the net angle) the filter
    learns about 0.27 m/s²; with the default (the net angle turned over twice the drift's
    correlation time must also reach that rate) and with the turn rate averaged over 5 s
    (``bias_turn_mean_s``) it does not invent one, nor with that net angle from the gyros alone
    (``bias_turn_gyro``). The tilt error stays bounded (the in-phase
    acceleration still pulls the gravity direction)."""
    rate = 200.0
    t, gyro, f, q = _rocking(150.0, rate, 6.0, 8.0, 8.0)
    learnt = {}
    tilt_rms = {}
    variants: dict[str, dict[str, float | bool]] = {
        "block rate": {"bias_turn_window_s": 0.0}, "net angle": {},
        "gyro net angle": {"bias_turn_gyro": True},
        "mean rate": {"bias_turn_window_s": 0.0, "bias_turn_mean_s": 5.0}}
    for name, kw in variants.items():
        est = make_estimator("stabplat", rate_hz=rate, earth_rate=False, **kw)
        parts = [est.update(t[i:i + 1000], gyro[i:i + 1000], f[i:i + 1000])
                 for i in range(0, len(t), 1000)]
        learnt[name] = float(np.abs(est.acc_bias).max())
        out_q = np.concatenate([p.q for p in parts])
        up_est = quat.rotate(quat.conjugate(out_q), np.array([0.0, 0.0, 1.0]))
        up_true = quat.rotate(quat.conjugate(q), np.array([0.0, 0.0, 1.0]))
        tilt = np.degrees(np.arccos(np.clip((up_est * up_true).sum(axis=1), -1.0, 1.0)))
        tilt_rms[name] = float(np.sqrt(np.mean(tilt[t > 100.0] ** 2)))
    assert learnt["block rate"] > 0.1  # m/s²: the prior's σ is 0.035, the truth zero
    assert learnt["net angle"] < 0.02
    assert learnt["gyro net angle"] < 0.02
    assert learnt["mean rate"] < 0.02
    assert tilt_rms["net angle"] < 1.5


@pytest.mark.parametrize("gyro_net_angle", [False, True])
def test_a_steady_turn_still_releases_the_accelerometer_bias(gyro_net_angle: bool) -> None:
    """The net-angle rule must not hold the bias where a turn does separate it: a platform
    tumbling at 10 °/s about its X axis (horizontal) with 0.08 m/s² of bias on its Y and Z
    accelerometers (2.3 σ of the prior), ideal otherwise. The bias then turns in ENU while
    gravity does not, so the filter learns it and the tilt stays at a hundredth of a degree
    (with the bias held at zero it would be off by 0.5°); the net angle from the estimated
    attitude (the default) or from the gyros alone (``bias_turn_gyro``) alike."""
    rate = 200.0
    n = int(120.0 * rate)
    t = np.arange(1, n + 1) / rate
    w = math.radians(10.0)
    gyro = np.tile([w, 0.0, 0.0], (n, 1))
    q_true = quat.exp_map(np.stack([w * t, np.zeros(n), np.zeros(n)], axis=1))
    bias = np.array([0.0, 0.08, 0.08])
    f = quat.rotate(quat.conjugate(q_true), np.array([0.0, 0.0, G])) + bias
    est = make_estimator("stabplat", rate_hz=rate, earth_rate=False,
                         bias_turn_gyro=gyro_net_angle)
    parts = [est.update(t[i:i + 1000], gyro[i:i + 1000], f[i:i + 1000])
             for i in range(0, n, 1000)]
    np.testing.assert_allclose(est.acc_bias, bias, atol=0.01)
    out_q = np.concatenate([p.q for p in parts])
    up_est = quat.rotate(quat.conjugate(out_q), np.array([0.0, 0.0, 1.0]))
    up_true = quat.rotate(quat.conjugate(q_true), np.array([0.0, 0.0, 1.0]))
    tilt = np.degrees(np.arccos(np.clip((up_est * up_true).sum(axis=1), -1.0, 1.0)))
    assert float(np.sqrt(np.mean(tilt[t > 60.0] ** 2))) < 0.1
