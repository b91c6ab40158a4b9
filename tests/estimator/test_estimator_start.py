"""`stabplat` in its first seconds: what the alignment leaves must not be spoilt by the first
gravity updates, made here on synthetic data (not the simulator, not the recordings)."""
from __future__ import annotations

import math

import numpy as np

from estimator import make_estimator
from estimator import quaternion as quat
from estimator.tilt import tilt_angle

G = 9.80665


def _vibrating_level_body(**params: object) -> tuple[np.ndarray, np.ndarray, str]:
    """12 s of a level body at rest on a mount vibrating at 30 m/s² RMS per axis (5-40 Hz),
    through ``stabplat`` with ``params``: (t (N,) s, tilt error (N,) degrees, final state)."""
    rate = 1000.0
    n = int(12.0 * rate)
    t = np.arange(1, n + 1) / rate
    rng = np.random.default_rng(7)
    freqs = rng.uniform(5.0, 40.0, (3, 24))
    phases = rng.uniform(0.0, 2.0 * math.pi, (3, 24))
    vib = np.sin(2.0 * math.pi * freqs[None] * t[:, None, None] + phases[None]).sum(axis=2)
    vib *= 30.0 / math.sqrt(24 / 2.0)  # m/s² RMS per axis
    acc = vib + np.array([0.0, 0.0, G])
    gyro = rng.normal(0.0, 1e-3, (n, 3))
    est = make_estimator("stabplat", rate_hz=rate, earth_rate=False, **params)
    q = np.concatenate([est.update(t[i:i + 50], gyro[i:i + 50], acc[i:i + 50]).q
                        for i in range(0, n, 50)])
    err = np.degrees(tilt_angle(q, np.tile(quat.IDENTITY, (n, 1))))
    return t, err, est.state


def test_the_low_passed_gravity_starts_from_the_alignment_not_one_vibrating_block() -> None:
    """A level body at rest on a mount that vibrates (30 m/s² RMS per axis, 5-40 Hz, zero
    mean, as the simulated vehicle's ±5 g): the alignment second averages the vibration
    down to a few degrees (3.8° here) and the filter then converges (under 2° from 6 s on,
    0.1° at 10 s). The low-passed gravity direction must start from that level: started
    from the first block after the alignment (the vibration of 50 ms, tens of degrees off) it
    held that offset for seconds while the filter followed it, here to 9.9° at 6 s (on the
    simulated vehicle 0.6° → 4.4° in 4 s)."""
    t, err, state = _vibrating_level_body()
    assert state == "running"
    assert float(err[t > 6.0].max()) < 2.0, float(err[t > 6.0].max())
    assert float(err[t > 10.0].max()) < 1.0


def test_lp_start_level_off_puts_back_the_start_from_the_first_block() -> None:
    """``lp_start_level=False`` is the rule before (the low-pass started from the first block
    after the alignment; docs/estimator.md, "Error growth over 15 minutes", isolates it with
    this switch): on the vibrating body above the filter then follows that block's offset
    (9.9° at 6 s), where the default is under 2°."""
    t, err_old, _ = _vibrating_level_body(lp_start_level=False)
    _, err_new, _ = _vibrating_level_body()
    assert float(err_new[t > 6.0].max()) < 2.0
    assert float(err_old[(t > 5.0) & (t < 7.0)].max()) > 5.0, float(err_old[t > 5.0].max())
