"""The sensors' error model (noise, bias, scale, lag) and the leads that undo their output filters.

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Error model of the sensors; defaults from the LCG50-500 / Model 11221 / F2812 datasheets.

    Gyros: ``gyro_noise`` rad/√s angle random walk (0.01 °/s/√Hz); ``gyro_sample_noise`` rad/s
    per-sample white noise that does not scale with the rate (the 12-bit ADC: 5.1e-3 rad/s per
    code, ~1 LSB rms); ``gyro_bandwidth_hz`` of the analog output filter;
    ``gyro_bias_sigma`` rad/s turn-on bias (0.05 °/s, random constant); ``gyro_gm_sigma`` rad/s
    and ``gyro_gm_tau_s`` s, the Gauss-Markov part sized from the bias instability (0.005 °/s,
    IEEE 952 floor convention); ``gyro_bias_walk`` rad/s/√s, slow wander of the constant;
    ``gyro_scale_sigma`` and ``gyro_misalignment_sigma`` (rad), the residual scale error and
    axis misalignment after nominal calibration (0.5 %, 1 mrad); ``gyro_g_sensitivity``
    (rad/s per m/s²), 1-σ of each of the nine g-sensitivity terms (±0.01 °/s/g uniform, a
    typical unit; the datasheet bounds it by 0.05 °/s/g: set it from your unit's calibration);
    ``pair_bias_sigma`` rad²/s², the bias of each pair term ``Δa/(2L)`` (5 mg sensor biases and
    0.5 % scale mismatch against 1 g, over 2 L = 0.2 m), ``pair_bias_walk`` rad²/s²/√s,
    ``pair_scale_sigma``, the scale error of each pair term (the mean of its two sensors'
    0.5 % scale errors: a constant of the unit, not noise); ``pair_mismatch_sigma`` and
    ``pair_cross_sigma`` (rad), the difference of a pair's two scale errors and of their axis
    tilts, through which a change of the specific force leaks into the pair difference.
    Accelerometers: ``acc_noise`` m/s²/√Hz per sensor (300 µg/√Hz), ``acc_sample_noise`` m/s²
    per sample per sensor (ADC: 0.27 m/s² per code); ``acc_bias_sigma`` m/s² per axis of the
    centre triad (5 mg per sensor, the pair average of two: /√2); ``acc_scale_sigma`` and
    ``acc_misalignment_sigma`` (rad), the centre triad's scale error and axis tilts (0.5 %
    and 1 mrad per sensor, /√2 for the pair average);
    ``acc_disturbance`` m/s², the standing level of specific force that is not gravity and not
    visible in ``|f| − g`` (horizontal accelerations, vibration); ``acc_bandwidth_hz`` of its
    output filter (first order, about 1.5 kHz).
    """

    gyro_noise: float = math.radians(0.01)
    gyro_sample_noise: float = 5.3e-3
    gyro_bandwidth_hz: float = 100.0
    gyro_bias_sigma: float = math.radians(0.05)
    gyro_gm_sigma: float = 9.3e-5
    gyro_gm_tau_s: float = 10.0
    gyro_bias_walk: float = 1.0e-8
    gyro_scale_sigma: float = 0.005
    gyro_misalignment_sigma: float = 1.0e-3
    gyro_g_sensitivity: float = math.radians(0.01) / 9.80665 / math.sqrt(3.0)
    pair_bias_sigma: float = 0.5
    pair_bias_walk: float = 0.01
    pair_scale_sigma: float = 0.005 / math.sqrt(2.0)
    pair_mismatch_sigma: float = 0.005 * math.sqrt(2.0)
    pair_cross_sigma: float = 1.0e-3 * math.sqrt(2.0)
    acc_noise: float = 300e-6 * 9.80665
    acc_sample_noise: float = 0.285
    acc_bias_sigma: float = 0.0347
    acc_scale_sigma: float = 0.005 / math.sqrt(2.0)
    acc_misalignment_sigma: float = 1.0e-3 / math.sqrt(2.0)
    acc_disturbance: float = 0.05
    acc_bandwidth_hz: float = 1500.0

    def gyro_sigma(self, rate_hz: float) -> float:
        """Per-sample white gyro noise, rad/s, at ``rate_hz`` (analog part band-limited)."""
        band = min(rate_hz, math.pi * self.gyro_bandwidth_hz)
        return math.sqrt(self.gyro_noise**2 * band + self.gyro_sample_noise**2)

    def acc_sigma(self, rate_hz: float) -> float:
        """Per-sample white noise of one accelerometer, m/s², at ``rate_hz``."""
        return math.sqrt(self.acc_noise**2 * rate_hz + self.acc_sample_noise**2)

    def arw(self, rate_hz: float) -> float:
        """Angle random walk rad/√s: the analog density plus the per-sample ADC noise."""
        return math.sqrt(self.gyro_noise**2 + self.gyro_sample_noise**2 / rate_hz)


def sensor_leads(model: SensorModel, rate_hz: float) -> tuple[float, float]:
    """``(lead_gyro, lead_acc)`` s for :func:`estimator._kernels.stream_blocks`.

    The time constants ``1/(2π f_c)`` of the gyros' and the accelerometers' first-order output
    filters (``gyro_bandwidth_hz``, ``acc_bandwidth_hz``; an infinite bandwidth is no filter,
    0). The gyro's lead is less half a sample: a sample is the rate at its instant, so the
    rotation over the interval before it is the trapezoid ``½ (ω_{j−1} + ω_j) dt``, i.e.
    ``ω_j dt − ½ dt Δω`` (docs/estimator.md, "Sensor lag")."""
    out = []
    for name in ("gyro_bandwidth_hz", "acc_bandwidth_hz"):
        f_c = getattr(model, name)
        if not f_c > 0.0:
            raise InputError(f"{name} must be positive, got {f_c!r}")
        out.append(0.0 if math.isinf(f_c) else 1.0 / (2.0 * math.pi * f_c))
    return out[0] - 0.5 / rate_hz, out[1]
