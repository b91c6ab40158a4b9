"""The reported tilt σ of `stabplat` where it follows the low-passed gravity direction: what
of a body's linear acceleration survives the low-pass depends on how fast that acceleration
changes, so the σ must too (docs/estimator.md, "Gravity"). Synthetic MEMS triad, level,
translating back and forth (bounded velocity), made here."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator import make_estimator
from estimator import quaternion as quat
from estimator.tilt import tilt_angle

G = 9.80665
RATE_HZ = 1000.0 / 3.5


def _run(
    t: np.ndarray, moving: np.ndarray, freq_hz: float, amp: float, params: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Tilt error and tilt σ (°, per sample) of a level body accelerating, where ``moving``,
    ``amp`` m/s² sin(2π f t) along x and cos(2π 0.77 f t) along y (MEMS noise, 50-sample
    calls, as the gateway feeds the estimator)."""
    n = len(t)
    rng = np.random.default_rng(1)
    a = np.zeros((n, 3))
    a[:, 0] = amp * np.sin(2.0 * math.pi * freq_hz * t) * moving
    a[:, 1] = amp * np.cos(2.0 * math.pi * 0.77 * freq_hz * t) * moving
    acc = a + np.array([0.0, 0.0, G]) + rng.normal(0.0, 0.05, (n, 3))
    gyro = rng.normal(0.0, math.radians(0.1), (n, 3))
    est = make_estimator("stabplat", rate_hz=RATE_HZ, earth_rate=False, **params)
    outs = [est.update(t[i:i + 50], gyro[i:i + 50], acc[i:i + 50]) for i in range(0, n, 50)]
    q = np.concatenate([o.q for o in outs])
    sig = np.concatenate([o.tilt_sigma_deg for o in outs])
    return np.degrees(tilt_angle(q, np.tile(quat.IDENTITY, (n, 1)))), sig


def _translating(freq_hz: float, amp: float, **params: float) -> tuple[float, float, float]:
    """``(tilt RMS °, σ RMS °, fraction within 2σ)`` from 20 s on, over 120 s of a level body
    accelerating ``amp`` m/s² sin(2π f t) along x and cos(2π 0.77 f t) along y."""
    n = int(120.0 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    err, sig = _run(t, np.ones(n, dtype=bool), freq_hz, amp, params)
    m = t > 20.0
    return (float(np.sqrt(np.mean(err[m] ** 2))), float(np.sqrt(np.mean(sig[m] ** 2))),
            float(np.mean(err[m] <= 2.0 * sig[m])))


def test_sigma_covers_a_slow_translation_that_survives_the_low_pass() -> None:
    """1 m/s² at 0.5 Hz: the two 1.5 s stages pass (1 + (ω τ/2)²)⁻² = 1.4 % of its power,
    and the estimate follows that (1.07° RMS). The σ from the motion's own frequency covers
    it (0.99 within 2σ); a fixed fraction of the raw power (0.006, the earlier model) gave
    0.60 within 2σ."""
    rms, _, within = _translating(0.5, 1.0)
    assert rms > 0.5  # the case is a real test of σ: the low-pass leaves an error
    assert within >= 0.9
    _, _, within_fixed = _translating(0.5, 1.0, lp_residual_fraction=0.006)
    assert within_fixed < 0.8


def test_sigma_is_not_widened_by_a_fast_translation_the_low_pass_removes() -> None:
    """2 m/s² at 1 Hz: 0.1 % of its power passes, the error is 0.11° RMS; σ stays under
    0.5° (with the fixed fraction of the raw power it was 0.94°)."""
    rms, sig, within = _translating(1.0, 2.0)
    assert rms < 0.3
    assert within >= 0.9
    assert sig < 0.5
    _, sig_fixed, _ = _translating(1.0, 2.0, lp_residual_fraction=0.006)
    assert sig_fixed > 0.8


def _translating_then_resting(**params: bool) -> dict[str, tuple[float, float, float]]:
    """Per phase, ``(tilt RMS °, σ RMS °, fraction within 2σ)``: the body of
    :func:`_translating` at 0.5 Hz, 1 m/s² for 80 s, then at rest for 20 s."""
    n = int(100.0 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    err, sig = _run(t, t < 80.0, 0.5, 1.0, params)
    phases = {"moving": (20.0, 80.0), "stopped": (80.0, 90.0), "later": (90.0, 100.0)}
    out = {}
    for name, (lo, hi) in phases.items():
        m = (t >= lo) & (t < hi)
        out[name] = (float(np.sqrt(np.mean(err[m] ** 2))), float(np.sqrt(np.mean(sig[m] ** 2))),
                     float(np.mean(err[m] <= 2.0 * sig[m])))
    return out


def test_sigma_of_the_followed_residual_goes_through_the_filters_gain() -> None:
    """The estimate takes up the low-pass's residual, and forgets it, at the filter's own gain
    per update; σ carried the same way (``lp_sigma_memory``, the default) covers the motion
    (1.44° RMS: 1.00 within 2σ) where σ set from each block's residual alone dips under the
    error (0.89), and still comes down once the body rests."""
    on = _translating_then_resting()
    off = _translating_then_resting(lp_sigma_memory=False)
    assert on["moving"][0] > 0.5  # the low-pass leaves an error to cover
    assert on["moving"][2] >= 0.95
    assert off["moving"][2] < 0.95
    assert on["stopped"][2] >= 0.9
    assert on["later"][1] < 0.6 * on["moving"][1]
