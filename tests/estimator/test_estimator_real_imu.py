"""`stabplat` on a generic MEMS triad, made here (not the shared recordings, not the simulator):
linear acceleration must not tilt it, and fast combined motion must not make it diverge.

The IMU is a plain triad at a MEMS rate and noise (0.1 °/s and 0.05 m/s² per sample, a gyro
offset of 0.5 °/s: ten times this board's prior), with no Earth rate; truth is integrated
sample by sample from the rate (integration.integrate_per_sample), the specific force is
``Rᵀ (a_lin + g e_z)``.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from estimator import make_estimator
from estimator import quaternion as quat
from estimator.integration import integrate_per_sample
from estimator.tilt import tilt_angle

FloatArray = NDArray[np.float64]
G = 9.80665
RATE_HZ = 1000.0 / 3.5  # 285.7 Hz, a common MEMS IMU rate
GYRO_OFFSET = np.radians([0.1, -0.1, 0.5])  # rad/s
GYRO_NOISE = math.radians(0.1)  # rad/s per sample
ACC_NOISE = 0.05  # m/s² per sample
# a filter that believes the accelerating frame tilts by atan(1.5 / g) = 8.7°
SUSTAINED_ACC = 1.5  # m/s²
TRUSTED_TILT_DEG = math.degrees(math.atan2(SUSTAINED_ACC, G))


def _imu(rate: FloatArray, acc_world: FloatArray, seed: int
         ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(t, gyro, acc, q_true)`` for a body turning at ``rate (N, 3)`` rad/s (body axes) and
    accelerating at ``acc_world (N, 3)`` m/s² (reference axes), from level."""
    n = len(rate)
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    q_true = integrate_per_sample(quat.IDENTITY, rate, np.full(n, 1.0 / RATE_HZ))
    r = quat.to_matrix(q_true)  # body → reference
    f_world = acc_world + np.array([0.0, 0.0, G])
    acc = np.einsum("nji,nj->ni", r, f_world) + rng.normal(0.0, ACC_NOISE, (n, 3))
    gyro = rate + GYRO_OFFSET + rng.normal(0.0, GYRO_NOISE, (n, 3))
    return t, gyro, acc, q_true


def _tilt_error_deg(t: FloatArray, gyro: FloatArray, acc: FloatArray, q_true: FloatArray,
                    **params: float) -> tuple[FloatArray, str]:
    est = make_estimator("stabplat", rate_hz=RATE_HZ, earth_rate=False, **params)
    parts = [est.update(t[i:i + 2000], gyro[i:i + 2000], acc[i:i + 2000])
             for i in range(0, len(t), 2000)]
    q = np.concatenate([p.q for p in parts])
    return np.degrees(tilt_angle(q, q_true)), est.state


def test_sustained_linear_acceleration_does_not_tilt_the_estimate() -> None:
    """10 s at rest, then 1.5 m/s² along x for 12 s (a vehicle speeding up, 8.7° of apparent
    tilt) while the body turns slowly about its vertical, then 1.5 m/s² the other way: the
    estimate stays level. A gravity update that trusts the accelerating frame follows the
    apparent vertical (8.7°) within a few of its time constants: the same filter taking
    gravity block by block with its sustained-acceleration and outlier tests switched off
    does, which shows the test bites."""
    n = int(40.0 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    rate = np.zeros((n, 3))
    rate[:, 2] = 0.05 * np.sin(2.0 * np.pi * t / 30.0)  # a slow yaw: the frame keeps moving
    acc_world = np.zeros((n, 3))
    acc_world[(t >= 10.0) & (t < 22.0), 0] = SUSTAINED_ACC
    acc_world[(t >= 26.0) & (t < 38.0), 0] = -SUSTAINED_ACC
    t, gyro, acc, q_true = _imu(rate, acc_world, seed=3)
    err, state = _tilt_error_deg(t, gyro, acc, q_true)
    accelerating = (acc_world[:, 0] != 0.0)
    assert state == "running"
    # at most half of what believing the accelerometers gives, at any instant
    assert float(err[accelerating].max()) < 0.5 * TRUSTED_TILT_DEG, float(err.max())
    assert float(np.sqrt(np.mean(err[t > 2.0] ** 2))) < 0.25 * TRUSTED_TILT_DEG
    # the same filter trusting the accelerating frame: gravity block by block, |f| − g read
    # as white, no gate
    trusting, _ = _tilt_error_deg(t, gyro, acc, q_true, gravity_lowpass_s=0.0,
                                  accel_corr_s=0.0, gravity_gate=1e9, adapt_s=1e9)
    assert float(trusting[accelerating].max()) > 0.5 * TRUSTED_TILT_DEG, float(trusting.max())


def test_fast_combined_motion_for_minutes_stays_bounded() -> None:
    """Three minutes of fast rotation (up to about 10 rad/s about every axis, changing) with
    oscillating translations of up to 2 g at 0.5-3 Hz, after 10 s at rest: the filter never
    diverges and its tilt error stays bounded (the held-out trial of this kind reached 18.6°
    RMS before)."""
    duration = 190.0
    n = int(duration * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    rng = np.random.default_rng(11)
    moving = np.clip((t - 10.0) / 2.0, 0.0, 1.0)  # rest, then a 2 s ramp into the motion
    rate = np.zeros((n, 3))
    acc_world = np.zeros((n, 3))
    for axis in range(3):
        for _ in range(4):
            f_hz = rng.uniform(0.1, 1.5)
            amp = rng.uniform(0.5, 2.5)
            rate[:, axis] += amp * np.sin(2.0 * np.pi * f_hz * t + rng.uniform(0, 2 * np.pi))
            f_hz = rng.uniform(0.5, 3.0)
            amp = rng.uniform(0.5, 5.0)  # m/s²
            acc_world[:, axis] += amp * np.sin(2.0 * np.pi * f_hz * t + rng.uniform(0, 2 * np.pi))
    rate *= moving[:, None]
    acc_world *= moving[:, None]
    t, gyro, acc, q_true = _imu(rate, acc_world, seed=12)
    err, state = _tilt_error_deg(t, gyro, acc, q_true)
    assert state == "running"
    assert np.all(np.isfinite(err))
    assert float(np.abs(np.degrees(rate)).max()) > 400.0  # it really is fast
    late = t > 12.0
    assert float(np.sqrt(np.mean(err[late] ** 2))) < 3.0, float(np.sqrt(np.mean(err[late] ** 2)))
    assert float(err[late].max()) < 10.0, float(err.max())


SIX_RATE_HZ = 1000.0
SIX_LEVER_M = 0.1
# the independent six-accelerometer case of issue #16: per-block gravity gave 0.5-0.65° there,
# its error growing through the run; low-passed in the reference frame it stays near 0.1°
SIX_TILT_RMS_MAX = 0.3  # degrees
SIX_COVERAGE_MIN = 0.9  # fraction of samples within 2σ


def _six_accelerometer_case(seed: int, duration_s: float
                            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(t, gyro, acc (N, 6), q_true)`` at 1 kHz: slow rotations (below 0.3 rad/s, periods of
    10-50 s) with sustained sinusoidal linear accelerations of 0.5-1.5 m/s² at 0.2-2 Hz,
    after 10 s at rest. Each sensor of pair i reads ``f_i ∓ L (|ω|² − ω_i²)`` (eq. 2) plus its
    own bias and noise."""
    n = int(duration_s * SIX_RATE_HZ)
    t = np.arange(n) / SIX_RATE_HZ
    rng = np.random.default_rng(seed)
    moving = np.clip((t - 10.0) / 2.0, 0.0, 1.0)
    rate = np.zeros((n, 3))
    acc_world = np.zeros((n, 3))
    for axis in range(3):
        for _ in range(2):
            rate[:, axis] += rng.uniform(0.05, 0.15) * np.sin(
                2.0 * np.pi * rng.uniform(0.02, 0.1) * t + rng.uniform(0, 2 * np.pi))
        for _ in range(2):
            acc_world[:, axis] += rng.uniform(0.5, 1.5) * np.sin(
                2.0 * np.pi * rng.uniform(0.2, 2.0) * t + rng.uniform(0, 2 * np.pi))
    acc_world[:, 2] *= 0.5  # mostly horizontal: what tilts a gravity direction
    rate *= moving[:, None]
    acc_world *= moving[:, None]
    q_true = integrate_per_sample(quat.IDENTITY, rate, np.full(n, 1.0 / SIX_RATE_HZ))
    r = quat.to_matrix(q_true)
    f = np.einsum("nji,nj->ni", r, acc_world + np.array([0.0, 0.0, G]))
    lever = SIX_LEVER_M * (np.sum(rate**2, axis=1)[:, None] - rate**2)  # L (|ω|² − ω_i²)
    acc = np.empty((n, 6))
    acc[:, 0::2] = f - lever + rng.normal(0.0, ACC_NOISE, (n, 3)) + rng.normal(0.0, 0.03, 3)
    acc[:, 1::2] = f + lever + rng.normal(0.0, ACC_NOISE, (n, 3)) + rng.normal(0.0, 0.03, 3)
    gyro = rate + np.radians([0.03, -0.02, 0.04]) + rng.normal(0.0, GYRO_NOISE, (n, 3))
    return t, gyro, acc, q_true


def _six_tilt(t: FloatArray, gyro: FloatArray, acc: FloatArray, q_true: FloatArray,
              **params: float) -> tuple[FloatArray, FloatArray]:
    est = make_estimator("stabplat", rate_hz=SIX_RATE_HZ, earth_rate=False,
                         lever_arm_m=(SIX_LEVER_M,) * 3, **params)
    parts = [est.update(t[i:i + 1000], gyro[i:i + 1000], acc[i:i + 1000])
             for i in range(0, len(t), 1000)]
    q = np.concatenate([p.q for p in parts])
    sigma = np.concatenate([p.tilt_sigma_deg for p in parts])
    return np.degrees(tilt_angle(q, q_true)), sigma


def test_six_accelerometers_under_sustained_oscillating_acceleration() -> None:
    """Slow rotations with 0.5-1.5 m/s² of sinusoidal acceleration at 0.2-2 Hz for two
    minutes: the tilt stays well below what those accelerations show (up to 9°), does not
    grow through the run, and its σ covers it. Gravity taken block by block (the filter
    before its low-pass) is pulled by them: the same data give it more than twice the error."""
    t, gyro, acc, q_true = _six_accelerometer_case(seed=21, duration_s=130.0)
    err, sigma = _six_tilt(t, gyro, acc, q_true)
    moving, last = t > 12.0, t > t[-1] - 30.0
    rms = float(np.sqrt(np.mean(err[moving] ** 2)))
    assert rms < SIX_TILT_RMS_MAX, rms
    assert float(np.sqrt(np.mean(err[last] ** 2))) < SIX_TILT_RMS_MAX
    assert float(np.mean(err[moving] <= 2.0 * sigma[moving])) >= SIX_COVERAGE_MIN
    per_block, _ = _six_tilt(t, gyro, acc, q_true, gravity_lowpass_s=0.0)
    assert float(np.sqrt(np.mean(per_block[moving] ** 2))) > 2.0 * rms
