"""The rest window against a servo-held platform: a drift below what the window resolves
must not be taken for rest (the static seed-5 failure, docs/estimator.md)."""
from __future__ import annotations

import numpy as np

from estimator.filters import RestWindow, SensorModel

RATE_HZ = 5000.0
FILTER_HZ = 20.0
GRAVITY = 9.80665
EARTH = np.array([0.0, 5.2e-5, 5.2e-5])  # rad/s, platform axes (about 45° latitude)


def _window(gyro_mean: np.ndarray, seed: int = 0) -> RestWindow:
    rng = np.random.default_rng(seed)
    model = SensorModel()
    win = RestWindow(2.0, FILTER_HZ)
    n = RATE_HZ / FILTER_HZ
    a_sigma = model.acc_sigma(RATE_HZ) / np.sqrt(2.0) / np.sqrt(n)
    for _ in range(win.size):
        f = np.array([0.0, 0.0, GRAVITY]) + rng.normal(0.0, a_sigma, 3)
        win.push(True, f, gyro_mean, 1.0 / FILTER_HZ)
    return win


def _at_rest(win: RestWindow, drift_est: np.ndarray, servo: bool) -> bool:
    return win.at_rest(
        EARTH + drift_est, np.full(3, 5e-5), SensorModel(), RATE_HZ, GRAVITY, True,
        servo_rate=EARTH if servo else None,
    )


def test_servo_held_platform_with_small_drift_is_not_rest() -> None:
    # servo-held: the gyros read the Earth rate exactly; the drift estimate (0.01 °/s) is
    # below the window's 3 σ, so the rest test alone cannot tell it from rest
    drift = np.array([1.7e-4, -2.0e-4, 0.0])
    win = _window(EARTH)
    assert _at_rest(win, drift, servo=False)  # the old, one-hypothesis test is fooled
    assert not _at_rest(win, drift, servo=True)


def test_true_rest_with_resolved_drift_is_rest() -> None:
    drift = np.array([1.5e-3, -1.0e-3, 6.0e-4])  # every axis well above the window's resolution
    win = _window(EARTH + drift)
    assert _at_rest(win, drift, servo=True)
    # and a servo-held platform with that drift fails the rest hypothesis itself
    assert not _at_rest(_window(EARTH), drift, servo=True)


def test_platform_against_a_gimbal_stop_is_not_rest() -> None:
    # the roll gimbal at its stop holds the X axis still (its gyro reads Earth rate + drift),
    # while the servo still nulls Y and Z to the Earth rate and the platform turns about them
    # at their drift: one axis rejecting the servo hypothesis is not enough (static seed 4)
    drift = np.array([1.3e-3, 2.0e-4, -1.0e-4])  # Y and Z below the window's resolution
    gyro = EARTH + np.array([drift[0], 0.0, 0.0])
    assert not _at_rest(_window(gyro), drift, servo=True)


def test_two_held_axes_are_not_rest_either() -> None:
    # roll and pitch both at their stops: X and Y read Earth rate + drift, Z is still nulled
    # by the servo; on static seed 2 the X and Y zero-rate rows this allowed drove the X drift
    # 0.06 °/s off, so every axis must reject the servo hypothesis
    drift = np.array([1.5e-3, -1.0e-3, 2.0e-4])
    axes = _window(EARTH + np.array([drift[0], drift[1], 0.0])).rest_axes(
        EARTH + drift, np.full(3, 5e-5), SensorModel(), RATE_HZ, GRAVITY, True, servo_rate=EARTH)
    assert not axes.any()
