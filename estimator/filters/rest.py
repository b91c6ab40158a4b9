"""Rest detection: the quiet-block test and the window that tells rest from a servo-held
platform.

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..core import Blocks
from .sensor_model import SensorModel

FloatArray = NDArray[np.float64]


def rest_detected(
    blocks: Blocks, b: int, gravity: float, model: SensorModel, rate_hz: float
) -> bool:
    """Block-level rest test: the spread of the gyros and accelerometers inside block ``b`` is
    what white noise alone gives (60 % margin) and ``|f|`` is within 2 % of g.

    Necessary, not sufficient: a platform held by its servo on a drifting gyro turns at the
    drift rate and looks just as quiet. :class:`RestWindow` adds the tests that tell them apart.
    """
    n = int(blocks.count[b])
    if n < 4:
        return False
    six = bool(np.isfinite(blocks.pair_mean[b, 0]))
    g_sample = model.gyro_sigma(rate_hz)
    a_sample = model.acc_sigma(rate_hz) / (math.sqrt(2.0) if six else 1.0)
    if blocks.gyro_std[b] > 1.6 * math.sqrt(3.0) * g_sample:
        return False
    if blocks.f_std[b] > 1.6 * math.sqrt(3.0) * a_sample:
        return False
    return abs(float(np.linalg.norm(blocks.f_mean[b])) - gravity) <= 0.02 * gravity


class RestWindow:
    """Rest over a sliding window of quiet blocks: gravity fixed in platform axes, no net rate.

    At true rest the specific force is constant in platform axes; a servo-held platform whose
    gyros drift turns at the drift rate, so its gravity direction moves. The window fits a
    straight line to the block-mean specific force and accepts rest only if the slope is
    within 3 σ of zero, and if the mean gyro rate, after Earth rate and the drift estimate, is
    within 3 σ of zero (noise and drift uncertainty). ``window_s`` s long.
    """

    def __init__(self, window_s: float, filter_rate_hz: float) -> None:
        self.size = max(4, int(round(window_s * filter_rate_hz)))
        self.reset()

    def reset(self) -> None:
        self.f: list[FloatArray] = []
        self.t: list[float] = []
        self.g: list[FloatArray] = []
        self.dur: list[float] = []
        self.clock = 0.0

    def push(self, quiet: bool, f_mean: FloatArray, gyro_mean: FloatArray, duration: float) -> None:
        self.clock += duration
        if not quiet:
            self.reset()
            return
        self.f.append(f_mean)
        self.t.append(self.clock - 0.5 * duration)
        self.g.append(gyro_mean)
        self.dur.append(duration)
        if len(self.f) > self.size:
            del self.f[0], self.t[0], self.g[0], self.dur[0]

    def at_rest(
        self,
        expected_rate: FloatArray,
        drift_sigma: FloatArray,
        model: SensorModel,
        rate_hz: float,
        gravity: float,
        six: bool,
        servo_rate: FloatArray | None = None,
    ) -> bool:
        """Whether any axis is believed at rest (:meth:`rest_axes`)."""
        return bool(np.any(self.rest_axes(expected_rate, drift_sigma, model, rate_hz, gravity,
                                          six, servo_rate)))

    def rest_axes(
        self,
        expected_rate: FloatArray,
        drift_sigma: FloatArray,
        model: SensorModel,
        rate_hz: float,
        gravity: float,
        six: bool,
        servo_rate: FloatArray | None = None,
    ) -> NDArray[np.bool_]:
        """Platform axes ``(3,)`` whose zero-rate measurement may be used (all False: no rest).

        ``expected_rate (3,)`` rad/s: Earth rate plus drift estimate, platform axes;
        ``drift_sigma (3,)`` rad/s its 1-σ. ``servo_rate (3,)`` rad/s: what the gyros of a
        servo-held platform read (the Earth rate); given, rest also needs the mean rate to
        differ from it beyond 3 σ in every axis (a gimbal at its stop holds one or two axes
        while the servo keeps nulling, and turning, the others)."""
        none = np.zeros(3, dtype=bool)
        if len(self.f) < self.size:
            return none
        t = np.asarray(self.t)
        f = np.asarray(self.f)
        dur = np.asarray(self.dur)
        tc = t - t.mean()
        sxx = float(np.sum(tc * tc))
        slope = tc @ (f - f.mean(axis=0)) / sxx  # m/s² per s, per axis
        n_per_block = dur * rate_hz
        a_sample = model.acc_sigma(rate_hz) / (math.sqrt(2.0) if six else 1.0)
        block_sigma = a_sample / np.sqrt(np.maximum(n_per_block, 1.0))
        slope_sigma = math.sqrt(float(np.sum(tc * tc * block_sigma**2))) / sxx
        if np.any(np.abs(slope) > 3.0 * slope_sigma + 1e-4 * gravity):
            return none
        total = float(dur.sum())
        mean_rate = (np.asarray(self.g) * dur[:, None]).sum(axis=0) / total
        noise = model.arw(rate_hz) / math.sqrt(total)
        limit = 3.0 * np.sqrt(noise**2 + drift_sigma**2)
        if not np.all(np.abs(mean_rate - expected_rate) < limit):
            return none
        if servo_rate is None:
            return np.ones(3, dtype=bool)
        # the alternative: a servo-held platform nulls its gyros to the Earth rate, so they
        # read servo_rate and the platform turns at the (unseen) drift. Rest is believed only
        # if the window rejects that alternative too; when the drift is below what the window
        # resolves the two look alike and a zero-rate update would pull the drift estimate to
        # zero (the static seed-5 failure, docs/estimator.md). Every axis must reject it: at
        # a gimbal stop (one or two axes held by it, the rest by the servo) the axes that do
        # were seen to be not at rest either (static seeds 2 and 4). The alternative predicts
        # servo_rate exactly, so it is rejected on the noise alone: the drift's uncertainty
        # (which stays at its prior about the vertical) is not part of that test
        resolved = np.abs(mean_rate - servo_rate) >= 3.0 * noise
        return resolved if bool(resolved.all()) else none
