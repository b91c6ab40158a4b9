"""The open estimators we compare against, run on the pair-averaged centre triad.

- ``vqf``: VQF (Laidig & Seel 2023), the real-time 6D filter ``vqf.VQF.updateBatch``, with its
  rest detection and motion bias estimation; default parameters.
- ``fusion``: Fusion (``imufusion``), the revised Madgwick AHRS with acceleration rejection,
  fed sample by sample (deg/s and g), ENU convention, default gain 0.5.
- ``madgwick``, ``mahony``, ``ekf``: from ``ahrs.filters`` with their defaults. (The EKF runs with
  its default ``frame="NED"``: fed our +g-up accelerometer it returns the same sensor → ENU
  tilt as the others, checked in the tests, while its ``"ENU"`` option diverged on this data.)
  These are pure Python loops, so they run on the triad block-averaged to ``python_rate_hz``
  (200 Hz by default, a common IMU rate: the mean rate over a block gives the same rotation as
  its samples up to coning terms far below the errors compared).

Conventions checked (tests/evaluation/test_evaluation_peers.py): all five return scalar-first
quaternions mapping sensor to earth axes; ``vqf`` and ``fusion`` (with ``CONVENTION_ENU``) use
ENU, and so do ``ahrs``' Madgwick and Mahony for an accelerometer that reads +g up. None of them
knows the initial azimuth, so :func:`align_heading` rotates each output about the vertical so
that its heading matches a reference at one instant (the evaluation uses the truth at t = 1 s).
Imports of the peer packages happen inside the functions: they are optional (``.[compare]``).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estimator import quaternion as quat

__all__ = ["PEERS", "PeerResult", "run_peer", "align_heading", "available_peers", "missing_peers"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PeerResult:
    """``t (M,)`` s, ``q (M, 4)`` platform → ENU, and the wall time in s."""

    t: FloatArray
    q: FloatArray
    seconds: float


def _decimate(t: FloatArray, gyro: FloatArray, acc: FloatArray, rate_hz: float, target_hz: float
              ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    k = max(1, int(round(rate_hz / target_hz)))
    n = (len(t) // k) * k
    if k == 1:
        return t, gyro, acc, rate_hz
    g = gyro[:n].reshape(-1, k, 3).mean(axis=1)
    a = acc[:n].reshape(-1, k, 3).mean(axis=1)
    return t[k - 1 : n : k], g, a, rate_hz / k


def _vqf(t: FloatArray, gyro: FloatArray, acc: FloatArray, rate_hz: float) -> FloatArray:
    from vqf import VQF

    f = VQF(1.0 / rate_hz)
    out = f.updateBatch(np.ascontiguousarray(gyro), np.ascontiguousarray(acc))
    return np.asarray(out["quat6D"], dtype=np.float64)


def _fusion(t: FloatArray, gyro: FloatArray, acc: FloatArray, rate_hz: float) -> FloatArray:
    import imufusion

    settings = imufusion.AhrsSettings(
        sample_rate=rate_hz,
        convention=imufusion.CONVENTION_ENU,
        gain=0.5,
        gyroscope_range=2000.0,
        acceleration_rejection=10.0,
        magnetic_rejection=0.0,
        rejection_timeout=5.0 * rate_hz,
    )
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    ahrs.set_sample_period(1.0 / rate_hz)
    g_dps = np.degrees(gyro)
    a_g = acc / 9.80665
    out = np.empty((len(t), 4))
    for i in range(len(t)):
        ahrs.update_no_magnetometer(g_dps[i], a_g[i])
        out[i] = ahrs.get_quaternion()
    return out


def _ahrs(name: str) -> Callable[[FloatArray, FloatArray, FloatArray, float], FloatArray]:
    def run(t: FloatArray, gyro: FloatArray, acc: FloatArray, rate_hz: float) -> FloatArray:
        import warnings

        from ahrs import filters

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if name == "ekf":
                f = filters.EKF(gyr=gyro, acc=acc, frequency=rate_hz, frame="NED")
            elif name == "madgwick":
                f = filters.Madgwick(gyr=gyro, acc=acc, frequency=rate_hz)
            else:
                f = filters.Mahony(gyr=gyro, acc=acc, frequency=rate_hz)
        return np.asarray(f.Q, dtype=np.float64)

    return run


PEERS: dict[str, tuple[Callable[[FloatArray, FloatArray, FloatArray, float], FloatArray], bool]] = {
    "vqf": (_vqf, False),
    "fusion": (_fusion, False),
    "madgwick": (_ahrs("madgwick"), True),
    "mahony": (_ahrs("mahony"), True),
    "ekf": (_ahrs("ekf"), True),
}


def available_peers() -> list[str]:
    """Names of the peers whose package is installed."""
    import importlib.util

    mods = {"vqf": "vqf", "fusion": "imufusion", "madgwick": "ahrs", "mahony": "ahrs",
            "ekf": "ahrs"}
    return [n for n, m in mods.items() if importlib.util.find_spec(m) is not None]


def missing_peers() -> list[str]:
    """Names of the peers whose package is not installed (the `compare` extra brings them)."""
    have = set(available_peers())
    return [n for n in PEERS if n not in have]


def run_peer(
    name: str,
    t: FloatArray,
    gyro: FloatArray,
    acc_triad: FloatArray,
    rate_hz: float,
    python_rate_hz: float = 200.0,
) -> PeerResult:
    """Run peer ``name`` on ``gyro (N, 3)`` rad/s and the centre triad ``acc_triad (N, 3)``."""
    func, slow = PEERS[name]
    if slow:
        tt, g, a, r = _decimate(t, gyro, acc_triad, rate_hz, python_rate_hz)
    else:
        tt, g, a, r = t, gyro, acc_triad, rate_hz
    start = time.perf_counter()
    q = func(tt, np.ascontiguousarray(g, dtype=np.float64),
             np.ascontiguousarray(a, dtype=np.float64), r)
    seconds = time.perf_counter() - start
    return PeerResult(np.asarray(tt), quat.normalize(q), seconds)


def align_heading(q: FloatArray, index: int, q_ref: FloatArray) -> FloatArray:
    """Rotate ``q (M, 4)`` about the reference vertical so that at sample ``index`` its heading
    (the platform X axis projected on the horizontal plane) matches that of ``q_ref (4,)``: the
    one degree of freedom a 6D filter cannot know, supplied once. Tilt is untouched."""

    def heading(qq: FloatArray) -> float:
        x = quat.rotate(qq, [1.0, 0.0, 0.0])
        if np.hypot(x[0], x[1]) < 1e-6:  # X vertical: use Y instead
            y = quat.rotate(qq, [0.0, 1.0, 0.0])
            return float(np.arctan2(y[1], y[0]) - np.pi / 2)
        return float(np.arctan2(x[1], x[0]))

    gamma = heading(np.asarray(q_ref, dtype=np.float64)) - heading(q[index])
    return quat.multiply(quat.exp_map([0.0, 0.0, gamma]), q)
