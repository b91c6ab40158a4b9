"""The three estimators, selectable by name: ``gyro``, ``paper`` and ``stabplat`` (default).

- ``gyro``: static alignment (eq. 1, levelled over the first ``align_s``), then gyro
  integration alone: the paper's "without accelerometer compensation".
- ``paper``: the paper's scheme once its misprints are fixed (eq. 3, 5, 6-8): the rates from
  the six accelerometers are the prediction, the gyro rates the measurement, and a 6-state
  Kalman filter on their difference ``Z = ω' − ω`` (rate increments p, q, r and angle increments
  φ, θ, ψ) corrects the gyro rates before integration.
- ``stabplat``: an error-state Kalman filter (filterpy) with attitude error (ENU), gyro drift
  (random constant + first-order Gauss-Markov), accelerometer bias and scale/misalignment, gyro
  scale/misalignment, and pair-term bias, scale and specific-force leakage states, whose
  attitude dynamics are eq. 6 (Earth-rate coupling at the configured latitude); the sensors'
  output filters are undone before integration. Measurements per filter block: the
  pair-averaged gravity direction with noise adapted to how far ``|f|`` is from 1 g and to
  the unexplained innovation power, the squared-rate consistency of the pair differences
  (their biases calibrated at low rate, the gyro scale at high rate), and a zero-rate update
  at true rest. See docs/estimator.md.

The maths are pure functions (``drift_dynamics``, ``gravity_measurement``, ...); the classes
are thin state holders over :class:`estimator.core.Estimator`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from . import quaternion as quat
from .core import Blocks, Estimator, euler_sigma
from .errors import InputError
from .tilt import levelling_rotation

__all__ = [
    "SensorModel",
    "GyroEstimator",
    "PaperEstimator",
    "StabplatEstimator",
    "drift_dynamics",
    "gravity_measurement",
    "gravity_jacobian",
    "sensor_leads",
    "rest_detected",
    "RestWindow",
    "skew",
    "schmidt_update",
    "predict_covariance",
    "bias_excitation_rate",
]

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


def _kron_rows(m: FloatArray, v: FloatArray) -> FloatArray:
    """``M kron(I, vᵀ)`` ``(rows, 9)``: the Jacobian of ``M X v`` in ``vec(X)`` (row-major), column
    block j being ``M[:, j] vᵀ``."""
    return (m[:, :, None] * v[None, None, :]).reshape(m.shape[0], 9)


def _matrix_prior(diagonal: float, off_diagonal: float) -> list[float]:
    """The variances of a row-major 3 × 3 error matrix: ``diagonal²`` on its diagonal (scale),
    ``off_diagonal²`` elsewhere (misalignment)."""
    var = np.full((3, 3), off_diagonal**2)
    np.fill_diagonal(var, diagonal**2)
    return list(var.reshape(-1))


def skew(v: FloatArray) -> FloatArray:
    """``[v×] (3, 3)`` so that ``[v×] w = v × w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# The error state's layout, by name (docs/estimator.md, the state table): every use of a
# block of x, P, Φ or H goes through these
PHI = slice(0, 3)  # attitude error φ, ENU, rad
TILT = slice(0, 2)  # its horizontal part
BIAS = slice(3, 6)  # random-constant gyro drift b, platform, rad/s
GM = slice(6, 9)  # Gauss-Markov gyro drift m, rad/s
DYNAMIC = slice(0, 9)  # the rows of Φ that differ from the identity: φ, b, m
ACC_BIAS = slice(9, 12)  # centre accelerometer bias a, m/s²
GYRO_SCALE = slice(12, 21)  # vec(δM), gyro scale and misalignment, row-major
G_SENS = slice(21, 30)  # vec(G), gyro g-sensitivity, rad/s per m/s²
PAIR_BIAS = slice(30, 33)  # bias p of each pair term, rad²/s²
PAIR_SCALE = slice(33, 36)  # scale k of each pair term
ACC_SCALE = slice(36, 45)  # vec(E), accelerometer scale and misalignment
PAIR_LEAK = slice(45, 54)  # vec(D), specific-force leakage of each pair difference
NX = 54
_EYE3 = np.eye(3)
_OFF_DIAGONAL_M2 = -2.0 * (np.ones((3, 3)) - np.eye(3))  # ∂s_i/∂ω_j = 2 ω_j for j ≠ i
# the drift's states b, m and vec(G), and P's block of them
_DRIFT_INDEX = np.r_[BIAS, GM, G_SENS]
_DRIFT_STATES = np.ix_(_DRIFT_INDEX, _DRIFT_INDEX)


def drift_dynamics(
    r_plat_to_ref: FloatArray,
    earth_rate_ref: FloatArray,
    duration: float,
    model: SensorModel,
    rate_hz: float,
    rate: FloatArray | None = None,
    specific_force: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Discrete transition ``Φ (NX, NX)`` and process noise ``Q (NX, NX)`` over ``duration`` s.

    Error state ``x = [φ (ENU, rad), b (rad/s), m (rad/s), a (m/s²), vec(δM), vec(G), p, k,
    vec(E), vec(D)]``: attitude error (``R_true = (I + [φ×]) R``), the random-constant and
    Gauss-Markov parts of the gyro drift, the centre accelerometer bias, the gyro
    scale/misalignment error ``δM`` and the gyro g-sensitivity ``G`` (rad/s per m/s²; both
    row-major, gyro = (I + δM) ω + b + m + G f), the pair terms' biases p and scales k, the
    accelerometers' scale/misalignment E (acc = (I + E) f + a) and the pair differences'
    leakage D, all but φ in platform axes; p wanders slowly, the others after m are constant.
    Continuous model, eq. 6 in vector form:
    ``φ̇ = −ω_ie × φ − R (b + m + δM ω + G f)`` (the minus because the estimates are removed
    from the gyros), ``ḃ = w_b``, ``ṁ = −m/τ + w_m``, ``ȧ = 0``, ``δṀ = 0``, ``Ġ = 0``.
    ``rate (3,)`` rad/s and ``specific_force (3,)`` m/s² are the block means (platform).
    Second-order Taylor expansion of ``exp(F Δt)``.
    """
    dt = float(duration)
    # F is zero outside rows 0:3 (φ) and the diagonal of rows 6:9 (m), so are F Δt and its
    # square; Φ = I + F Δt + ½ (F Δt)² is filled by those blocks, in the dense sum's order
    top = np.zeros((3, NX))  # rows 0:3 of F Δt
    top[:, PHI] = -skew(earth_rate_ref) * dt  # eq. 6: Earth-rate coupling of the error angles
    top[:, BIAS] = -r_plat_to_ref * dt  # eq. 6: the drifts drive the error angles
    top[:, GM] = top[:, BIAS]
    if rate is not None:
        # δM ω = kron(I, ωᵀ) vec(δM): column block j of -R·kron is -R[:, j] ωᵀ
        top[:, GYRO_SCALE] = -_kron_rows(r_plat_to_ref, rate) * dt
    if specific_force is not None:
        top[:, G_SENS] = -_kron_rows(r_plat_to_ref, specific_force) * dt
    gm = (-1.0 / model.gyro_gm_tau_s) * dt  # the diagonal of rows 6:9: ṁ = −m/τ
    # rows 0:3 of (F Δt)²: the φ columns of F Δt times its rows 0:3, and the m columns times
    # the m diagonal
    top_sq = top[:, PHI] @ top
    top_sq[:, GM] += top[:, GM] * gm
    phi = np.eye(NX)
    phi[PHI] += top
    phi[PHI] += 0.5 * top_sq
    phi[6, 6] = phi[7, 7] = phi[8, 8] = (1.0 + gm) + 0.5 * (gm * gm)
    q_b = model.gyro_bias_walk**2 * dt
    q_m = model.gyro_gm_sigma**2 * (1.0 - math.exp(-2.0 * dt / model.gyro_gm_tau_s))
    # angle random walk, plus the drift noise integrated into attitude inside the step
    q_phi = model.arw(rate_hz) ** 2 * dt + (q_b + q_m) * dt * dt / 3.0
    q_a = (1e-5**2) * dt
    # pair-term biases wander as the attitude moves the accelerometers' g-coupling
    q_p = model.pair_bias_walk**2 * dt
    q = np.diag([q_phi] * 3 + [q_b] * 3 + [q_m] * 3 + [q_a] * 3 + [0.0] * 18 + [q_p] * 3
                + [0.0] * 21)
    return phi, q


def predict_covariance(p: FloatArray, phi: FloatArray, q: FloatArray) -> FloatArray:
    """``Φ P Φᵀ + Q`` ``(NX, NX)`` for the ``Φ`` of :func:`drift_dynamics`, which differs from
    the identity only in its rows 0:9: only those rows of ``Φ P`` and those columns of
    ``(Φ P) Φᵀ`` are products, the rest are copies (the dense products' values: the terms
    left out are exact zeros)."""
    m = p.copy()
    m[DYNAMIC] = phi[DYNAMIC] @ p
    m[:, DYNAMIC] = m @ phi[DYNAMIC].T
    m += q
    return m


def schmidt_update(
    x: FloatArray,
    p: FloatArray,
    z: FloatArray,
    h: FloatArray,
    r: FloatArray,
    consider: NDArray[np.bool_] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Kalman update with Schmidt *consider* states, Joseph form: ``(x (n,), P (n, n))``.

    ``z (k,)``, ``H (k, n)``, ``R (k, k)``; ``consider (n,)`` marks the states whose estimate is
    held (their rows of the gain are zero) while their uncertainty and its correlations stay
    in P and so still widen the innovation covariance and the other states' σ. The Joseph form
    ``P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` is exact for any gain, so P stays the covariance
    of the actual error; with no consider state this is the ordinary optimal update. It is
    evaluated expanded, ``P − K (P Hᵀ)ᵀ − P Hᵀ Kᵀ + K S Kᵀ`` (the same matrix, without the
    n × n × n products; unlike the product form it does not guard against a negative
    variance by construction, which the noise floors of R make moot here).
    """
    ph = p @ h.T
    s = h @ ph + r
    k = np.linalg.solve(s, ph.T).T  # K = P Hᵀ S⁻¹ (S symmetric)
    if consider is not None:
        k[consider] = 0.0
    x_new = x + k @ (z - h @ x)
    # the Joseph form expanded: (I − KH) P (I − KH)ᵀ + K R Kᵀ = P − K (PHᵀ)ᵀ − PHᵀ Kᵀ + K S Kᵀ,
    # equal for any K, in products of n × k instead of n × n
    ks = k @ s
    p_new = p - k @ ph.T - ph @ k.T + ks @ k.T
    return x_new, 0.5 * (p_new + p_new.T)


def _drift_jacobian(f_g: FloatArray) -> FloatArray:
    """``∂(b + m + G f_g)/∂(b, m, vec(G))`` ``(3, 15)``: ``[I, I, kron(I, f_gᵀ)]``."""
    j = np.zeros((3, 15))
    j[:, 0:3] = _EYE3
    j[:, 3:6] = _EYE3
    j[0, 6:9] = f_g
    j[1, 9:12] = f_g
    j[2, 12:15] = f_g
    return j


def bias_excitation_rate(model: SensorModel, gravity: float) -> float:
    """Rotation rate, rad/s, above which the centre accelerometer bias is worth learning.

    The bias enters the gravity direction rotated into ENU, ``R a / g``; it is told apart from
    a tilt error only by how ``R a`` moves as the platform turns: over one Gauss-Markov
    correlation time τ that is ``ω τ σ_a / g``. In the same time the unresolved drift moves
    the tilt by about ``σ_m τ``. The rotation separates the two only when the first exceeds
    the second: ``ω > σ_m g / σ_a`` (1.5 °/s for this board). Below it (a servo-held platform
    drifting at 0.1 °/s, a stabilised ship) the bias is a consider state.
    """
    return model.gyro_gm_sigma * gravity / model.acc_bias_sigma


def gravity_measurement(
    f_mean: FloatArray, q_mid: FloatArray, gravity: float
) -> tuple[FloatArray, FloatArray, float]:
    """Gravity-direction measurement: ``z (2,)``, ``H (2, NX)``, and ``|f|`` m/s².

    ``f_mean (3,)`` m/s², the centre specific force (platform frame) corrected with the current
    estimates; the rest is :func:`gravity_jacobian`.
    """
    r = quat.to_matrix1(q_mid)
    f_ref = r @ f_mean
    norm = math.sqrt(float(f_ref @ f_ref))
    return f_ref[:2] / norm, gravity_jacobian(r, f_mean, gravity), norm


def gravity_jacobian(r_mid: FloatArray, f_plat: FloatArray, gravity: float) -> FloatArray:
    """``H (2, NX)`` of the gravity direction (eq. 1 in error form).

    The accelerometers read ``(I + E) f + a``; with the estimates removed, what is left of a
    small ENU attitude error φ, bias error ``a`` and scale/misalignment error ``E`` is
    ``R f/|f| ≈ e_z + e_z × φ + R (a + E f)/g``, so the horizontal components are
    ``z = (−φ_y, φ_x) + (R (a + E f))_{x,y} / g``, with ``E f = kron(I, fᵀ) vec(E)``.
    """
    h = np.zeros((2, NX))
    h[0, 1] = -1.0
    h[1, 0] = 1.0
    h[:, ACC_BIAS] = r_mid[0:2, :] / gravity
    h[:, ACC_SCALE] = _kron_rows(r_mid[0:2, :], f_plat) / gravity
    return h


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


class _AlignedEstimator(Estimator):
    """Shared static alignment: level over the first ``align_s`` by averaging gravity in ENU."""

    model: SensorModel

    def _configure(self, **params: Any) -> None:
        names = {f.name for f in fields(SensorModel)}
        model_kw = {k: float(params.pop(k)) for k in list(params) if k in names}
        self.model = replace(SensorModel(), **model_kw)
        # the paper's integration as it has it: the sensors' lag is not undone unless asked
        if bool(params.pop("lag_compensation", False)):
            self._lead_gyro, self._lead_acc = sensor_leads(self.model, self.rate_hz)
        self._take_params(params)

    def _take_params(self, params: dict[str, Any]) -> None:
        if params:
            raise InputError(f"{self.method}: unknown parameter(s) {sorted(params)}")

    def _reset_filter(self) -> None:
        self._f_sum = np.zeros(3)
        self._align_count = 0
        self._t_elapsed = 0.0
        self._align_sigma = math.radians(2.0)

    def _start(self, blocks: Blocks, b: int) -> None:
        super()._start(blocks, b)
        self._reset_filter()
        self._sigma = self._open_loop_sigma(0.0)
        self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])

    def _level(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> FloatArray:
        """During alignment: rotate ``q_end`` so the averaged gravity (ENU) is vertical (eq. 1)."""
        self._f_sum += quat.rotate(q_mid, blocks.f_mean[b]) * blocks.count[b]
        self._align_count += int(blocks.count[b])
        corr = levelling_rotation(self._f_sum)
        self._f_sum = quat.rotate(corr, self._f_sum)
        six = bool(np.isfinite(blocks.pair_mean[b, 0]))
        a_sample = self.model.acc_sigma(self.rate_hz) / (math.sqrt(2.0) if six else 1.0)
        noise = a_sample / math.sqrt(self._align_count) / self.gravity
        self._align_sigma = math.hypot(noise, self.model.acc_bias_sigma / self.gravity)
        return quat.multiply(corr, q_end)

    def _open_loop_sigma(self, since_align_s: float) -> FloatArray:
        """1-σ (roll, pitch, azimuth) rad of gyro integration ``since_align_s`` after levelling."""
        m = self.model
        t = max(since_align_s, 0.0)
        # the constant part at 1 g: turn-on bias and g-sensitivity (three terms per axis)
        drift = math.hypot(m.gyro_bias_sigma, math.sqrt(3.0) * m.gyro_g_sensitivity * 9.80665) * t
        gm = m.gyro_gm_sigma * math.sqrt(2.0 * m.gyro_gm_tau_s * t)  # GM drift integrated
        walk = m.arw(self.rate_hz) * math.sqrt(t)
        tilt = math.sqrt(self._align_sigma**2 + drift**2 + gm**2 + walk**2)
        az = math.sqrt(self.initial_azimuth_sigma**2 + drift**2 + gm**2 + walk**2)
        return np.array([tilt, tilt, az])


class GyroEstimator(_AlignedEstimator):
    """``gyro``: levelled from eq. 1 over the first ``align_s``, then the gyros alone."""

    method: ClassVar[str] = "gyro"

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        self._t_elapsed += float(blocks.duration[b])
        if self._t_elapsed <= self.align_s:
            self._q = self._level(blocks, b, q_mid, q_end)
            self._sigma = self._open_loop_sigma(0.0)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])
        else:
            self._q = q_end
            self._sigma = self._open_loop_sigma(self._t_elapsed - self.align_s)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])


class PaperEstimator(_AlignedEstimator):
    """``paper``: accelerometer rates as prediction, gyro rates as measurement (eq. 3, 6-8).

    After the static alignment (eq. 1), a 6-state Kalman filter on ``X = [p, q, r, φ, θ, ψ]``
    (rate increments and the angle increments they integrate to) takes ``Z = ω' − ω``
    (eq. 7: accelerometer rate minus gyro rate, per axis) and its rate increments are fed back
    into the gyro rates before the quaternion integration (eq. 4-5). Parameters:
    ``rate_sigma`` rad/s (the floor of the noise on Z; default the paper's σ1..σ3 read as °/s),
    ``rate_tau_s`` (correlation time of p, q, r), ``min_significance`` (how many σ a squared rate
    must clear before its square root is used: below that, eq. 3 carries no information).
    """

    method: ClassVar[str] = "paper"
    PAPER_SIGMA_DPS: ClassVar[tuple[float, ...]] = (0.1511, 0.1328, 0.1102, 0.0827, 0.2664, 0.0698)

    def _take_params(self, params: dict[str, Any]) -> None:
        self.rate_tau_s = float(params.pop("rate_tau_s", 100.0))
        self.min_significance = float(params.pop("min_significance", 4.0))
        sig = params.pop("rate_sigma", None)
        self.rate_sigma = (
            np.radians(self.PAPER_SIGMA_DPS[:3]) if sig is None else np.full(3, float(sig))
        )
        super()._take_params(params)

    def _reset_filter(self) -> None:
        super()._reset_filter()
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf.P = np.diag([self.model.gyro_bias_sigma**2] * 3 + [1e-8] * 3)

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        dt = float(blocks.duration[b])
        self._t_elapsed += dt
        m = self.model
        if self._t_elapsed <= self.align_s:
            self._q = self._level(blocks, b, q_mid, q_end)
            self._sigma = self._open_loop_sigma(0.0)
            self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])
            return
        a = math.exp(-dt / self.rate_tau_s)
        phi = np.eye(6)
        phi[0:3, 0:3] *= a
        phi[3:6, 0:3] = np.eye(3) * dt  # the angle increments integrate the rate increments
        qd = np.zeros((6, 6))
        qd[0:3, 0:3] = np.eye(3) * m.gyro_bias_sigma**2 * (1.0 - a * a)
        qd[3:6, 3:6] = np.eye(3) * m.arw(self.rate_hz) ** 2 * dt
        self.kf.predict(F=phi, Q=qd)  # eq. 8, X_k = Φ X_{k−1} + W_{k−1}
        pair = blocks.pair_mean[b]
        if np.all(np.isfinite(pair)):
            gyro = blocks.gyro_mean[b] - self._drift
            sq = 0.5 * pair.sum() - pair  # corrected eq. 3: ω_i² = ½ Σ s − s_i
            n = max(int(blocks.count[b]), 1)
            # σ of the block-mean squared rates: three pair terms, each Δa/(2L)
            s_sigma = math.sqrt(2.0) * m.acc_sigma(self.rate_hz) / (2.0 * self.lever_arm_m)
            sq_sigma = float(np.sqrt(0.75 * np.sum(s_sigma**2) / n))
            usable = sq > self.min_significance * sq_sigma
            if np.any(usable):
                mag = np.sqrt(np.maximum(sq, 0.0))
                acc_rate = np.sign(gyro) * mag  # the sign is not observable: take the gyro's
                z = acc_rate - gyro  # eq. 7: Z = ω' − ω
                # noise of a square root: d√x = dx / (2√x)
                r_diag = self.rate_sigma**2 + (sq_sigma / (2.0 * np.maximum(mag, 1e-9))) ** 2
                idx = np.flatnonzero(usable)
                self.kf.update(z[idx].reshape(-1, 1), R=np.diag(r_diag[idx]), H=self.kf.H[idx])
        x = self.kf.x.reshape(-1)
        # the rate increments correct the gyros (the paper's feedback to the gyros)
        self._drift = self._drift - x[0:3]
        self.kf.x[0:3] = 0.0
        self._q = q_end
        self._sigma = self._open_loop_sigma(self._t_elapsed - self.align_s)
        self._tilt_sigma = math.sqrt(2.0) * float(self._sigma[0])


class StabplatEstimator(Estimator):
    """``stabplat``: the error-state Kalman filter of docs/estimator.md (filterpy underneath).

    Parameters (all optional; one set for every rate and sensor): the :class:`SensorModel`
    fields, ``gravity_gate`` (innovation σ above which a gravity update is de-weighted),
    ``zero_rate`` (bool, rest updates), ``squared_rate`` (bool, pair-difference updates),
    ``initial_tilt_sigma_deg``, ``g_sensitivity_states`` (bool, G estimated instead of
    considered), ``pair_leak_states`` (bool, the leakage states D), ``lag_compensation``
    (bool, undo the sensors' output filters), and the tuning-free windows of
    docs/estimator.md (``rest_window_s``, ``adapt_s``, ...).
    """

    method: ClassVar[str] = "stabplat"
    DEFAULT_FILTER_RATE_HZ: ClassVar[float] = 20.0

    def _configure(self, **params: Any) -> None:
        names = {f.name for f in fields(SensorModel)}
        model_kw = {k: float(params.pop(k)) for k in list(params) if k in names}
        self.model = replace(SensorModel(), **model_kw)
        self.gravity_gate = float(params.pop("gravity_gate", 3.0))
        self.use_zero_rate = bool(params.pop("zero_rate", True))
        self.use_squared_rate = bool(params.pop("squared_rate", True))
        self.rest_window_s = float(params.pop("rest_window_s", 2.0))
        self.rest_drift_sigma = float(params.pop("rest_drift_sigma", 2.5e-4))
        self.adapt_s = float(params.pop("adapt_s", 5.0))
        self.accel_corr_s = float(params.pop("accel_corr_s", 2.0))
        self.gravity_window_s = float(params.pop("gravity_window_s", 0.0))
        self.align_floor_deg = float(params.pop("align_floor_deg", 0.3))
        # g-sensitivity: estimated (True) or, by default, Schmidt consider states about the
        # specific force at the start, so σ carries the drift's change as the platform tilts
        # (docs/estimator.md)
        self.g_states = bool(params.pop("g_sensitivity_states", False))
        self.initial_tilt_sigma = math.radians(float(params.pop("initial_tilt_sigma_deg", 5.0)))
        self.leak_states = bool(params.pop("pair_leak_states", True))
        # undo the sensors' first-order output filters (docs/estimator.md, "Sensor lag")
        if bool(params.pop("lag_compensation", True)):
            self._lead_gyro, self._lead_acc = sensor_leads(self.model, self.rate_hz)
        if params:
            raise InputError(f"stabplat: unknown parameter(s) {sorted(params)}")

    def _reset_filter(self) -> None:
        m = self.model
        self.kf = KalmanFilter(dim_x=NX, dim_z=2)
        # without g-sensitivity states its value at 1 g is one more constant bias
        g_bias = math.sqrt(3.0) * m.gyro_g_sensitivity * self.gravity
        bias0 = m.gyro_bias_sigma if self.g_states else math.hypot(m.gyro_bias_sigma, g_bias)
        g_prior = m.gyro_g_sensitivity**2
        on = 1.0 if self.leak_states else 0.0
        self.kf.P = np.diag(
            [self.initial_tilt_sigma**2] * 2
            + [self.initial_azimuth_sigma**2]
            + [bias0**2] * 3
            + [m.gyro_gm_sigma**2] * 3
            + [m.acc_bias_sigma**2] * 3
            + _matrix_prior(m.gyro_scale_sigma, m.gyro_misalignment_sigma)
            + [g_prior] * 9
            + [m.pair_bias_sigma**2] * 3
            + [m.pair_scale_sigma**2] * 3
            + _matrix_prior(m.acc_scale_sigma, m.acc_misalignment_sigma)
            + _matrix_prior(on * m.pair_mismatch_sigma, on * m.pair_cross_sigma)
        )
        self._pair_bias = np.zeros(3)
        self._gsens = np.zeros((3, 3))
        self._f_last = np.array([0.0, 0.0, self.gravity])
        # consider mode: b is the drift at this specific force, G acts on the change from it
        self._f_ref = np.zeros(3) if self.g_states else np.array([0.0, 0.0, self.gravity])
        self._dm = np.zeros((3, 3))
        self._bias = np.zeros(3)
        self._gm = np.zeros(3)
        self._acc_bias = np.zeros(3)
        # (I + E)⁻¹ of the estimated accelerometer scale/misalignment E: f = C (acc − a)
        self._acc_mat = np.zeros((3, 3))
        self._acc_corr = np.eye(3)
        self._pair_leak = np.zeros((3, 3))
        self._f_leak_ref = np.array([0.0, 0.0, self.gravity])
        self.rest = False
        self.rest_blocks = 0
        self._innovation_var = 0.0
        self._g_sum = np.zeros(3)
        self._g_n = 0
        self._g_dt = 0.0
        self._g_excess = 0.0
        self._t_elapsed = 0.0
        self._f_sum = np.zeros(3)
        self._f_sq = 0.0
        self._align_count = 0
        self._align_blocks = 0
        # what the alignment second says about this IMU (_learn_from_alignment)
        self._al_gyro = np.zeros(3)
        self._al_f_var = 0.0
        self._al_f_norm = 0.0
        self._g_ref = self.gravity
        self._rest_window = RestWindow(self.rest_window_s, self.filter_rate_hz)
        self._excitation_rate = bias_excitation_rate(m, self.gravity)
        # per-sample noise variance of each pair term s_i = Δa_i / (2 L_i) and of the gyros
        self._two_lever = 2.0 * self.lever_arm_m
        self._pair_term_var = (math.sqrt(2.0) * m.acc_sigma(self.rate_hz) / self._two_lever) ** 2
        self._gyro_var = m.gyro_sigma(self.rate_hz) ** 2
        # the pair-term scales are never told apart from the gyro scale (both scale the same
        # squares), so they are always consider states; the accelerometer bias only when the
        # platform turns too slowly to separate it from tilt
        self._consider_always = np.zeros(NX, dtype=bool)
        self._consider_always[PAIR_SCALE] = True
        if not self.g_states:
            self._consider_always[G_SENS] = True
        self._consider_acc = self._consider_always.copy()
        self._consider_acc[ACC_BIAS] = True
        self._consider_acc[ACC_SCALE] = True

    def _start(self, blocks: Blocks, b: int) -> None:
        super()._start(blocks, b)
        self._reset_filter()
        # a first block taken in vibration or acceleration is a poor level: widen the prior
        spread = math.atan2(float(blocks.f_std[b]) + abs(
            float(np.linalg.norm(blocks.f_mean[b])) - self.gravity), self.gravity)
        tilt0 = min(max(self.initial_tilt_sigma, spread), math.radians(60.0))
        f0 = blocks.f_mean[b]
        self._f_leak_ref = self.gravity * f0 / max(float(np.linalg.norm(f0)), 1e-9)
        if not self.g_states:
            self._f_ref = self._f_leak_ref.copy()
        self.kf.P[0, 0] = self.kf.P[1, 1] = tilt0**2
        self._sigma = euler_sigma(self._q, self.kf.P[PHI, PHI])
        self._tilt_sigma = math.sqrt(max(float(self.kf.P[0, 0] + self.kf.P[1, 1]), 0.0))

    def _gravity_update(
        self,
        r_mid: FloatArray,
        f_plat: FloatArray,
        six: bool,
        z_rows: list[FloatArray],
        h_rows: list[FloatArray],
        r_diag: list[float],
        p: FloatArray,
    ) -> None:
        """One gravity-direction measurement from the window's mean specific force (ENU)."""
        m = self.model
        window = self._g_dt
        f_ref = self._g_sum / max(self._g_n, 1)
        fnorm = math.sqrt(float(f_ref @ f_ref))
        z = f_ref[:2] / fnorm
        hz = gravity_jacobian(r_mid, f_plat, self.gravity)
        a_sample = m.acc_sigma(self.rate_hz) / (math.sqrt(2.0) if six else 1.0)
        noise2 = a_sample**2 / max(self._g_n, 1)
        # |f| above 1 g by e means a horizontal acceleration of about √(2 g e) (e beyond noise);
        # a sustained one (a turn, braking) is not white: one window of it is as informative
        # as a whole correlation time, so its variance is scaled up by τ / window
        excess = max(self._g_excess / window - 3.0 * a_sample / math.sqrt(
            max(self._g_n / max(window * self.filter_rate_hz, 1.0), 1.0)), 0.0)
        sustained = 2.0 * self.gravity * excess * max(self.accel_corr_s / window, 1.0)
        disturbance2 = max(m.acc_disturbance**2 + sustained, self._innovation_var * self.gravity**2)
        sig2 = (noise2 + disturbance2) / self.gravity**2
        hph = hz @ p @ hz.T
        # z S⁻¹ z with S = H P Hᵀ + σ² I (2 × 2, symmetric)
        s00, s01, s11 = hph[0, 0] + sig2, hph[0, 1], hph[1, 1] + sig2
        z0, z1 = float(z[0]), float(z[1])
        d2 = float((s11 * z0 * z0 - 2.0 * s01 * z0 * z1 + s00 * z1 * z1)
                   / (s00 * s11 - s01 * s01))
        # adaptive noise: a running mean (τ = adapt_s) of the window innovation power beyond
        # what the filter explains, each window's share clipped so one outlier cannot rule it
        trace = float(hph[0, 0] + hph[1, 1])
        excess_power = 0.5 * float(z @ z) - 0.5 * trace - noise2 / self.gravity**2
        cap = 25.0 * max(sig2, 1e-12)
        w = min(window / self.adapt_s, 1.0)
        self._innovation_var += w * (min(max(excess_power, 0.0), cap) - self._innovation_var)
        if d2 > self.gravity_gate**2:  # robust: an outlier is de-weighted, never trusted
            sig2 *= (d2 / self.gravity_gate**2) ** 2
        z_rows.append(z)
        h_rows.append(hz)
        r_diag += [sig2, sig2]
        self._g_sum = np.zeros(3)
        self._g_n = 0
        self._g_dt = 0.0
        self._g_excess = 0.0

    def _align(
        self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray, six: bool
    ) -> None:
        """Self-alignment over the first ``align_s``: level on the mean specific force (ENU),
        with its spread as the tilt uncertainty; at the end, one gravity update with that noise
        gives the tilt its correlation with the accelerometer-bias states."""
        f_plat = self._corrected(blocks.f_mean[b])
        f_ref = quat.rotate(q_mid, f_plat)
        n = int(blocks.count[b])
        self._f_sum += f_ref * n
        self._f_sq += np.sum(f_ref[:2] ** 2) * n
        self._align_count += n
        self._align_blocks += 1
        self._al_gyro += blocks.gyro_mean[b] * n
        self._al_f_var += float(blocks.f_std[b]) ** 2 / 3.0 * n
        self._al_f_norm += float(np.linalg.norm(blocks.f_mean[b])) * n
        corr = levelling_rotation(self._f_sum)
        self._f_sum = quat.rotate(corr, self._f_sum)
        self._q = quat.multiply(corr, q_end)
        mean_h = self._f_sum[:2] / self._align_count
        spread2 = max(self._f_sq / self._align_count - float(mean_h @ mean_h), 0.0) / 2.0
        a_sample = self.model.acc_sigma(self.rate_hz) / (math.sqrt(2.0) if six else 1.0)
        # block means are correlated in vibration: count blocks, not samples, for the spread
        var = (a_sample**2 / self._align_count + spread2 / self._align_blocks) / self.gravity**2
        # a slow acceleration (a ship's sway) biases a one-second mean without showing in its
        # spread: the alignment is never trusted beyond align_floor_deg
        var = max(var, math.radians(self.align_floor_deg) ** 2)
        p = self.kf.P
        p[TILT, :] = 0.0
        p[:, TILT] = 0.0
        m = self.model
        p[0, 0] = p[1, 1] = (max(var, 1e-12) + (m.acc_bias_sigma / self.gravity) ** 2
                             + m.acc_misalignment_sigma**2)
        if self._t_elapsed + float(blocks.duration[b]) > self.align_s:  # the last block
            self._learn_from_alignment(six, int(blocks.count[b]), q_end)
            p[0, 0] = p[1, 1] = math.radians(10.0) ** 2
            _, hz, _ = gravity_measurement(f_plat, self._q, self.gravity)
            self.kf.update(np.zeros((2, 1)), R=np.eye(2) * max(var, 1e-12), H=hz)
            self.kf.x[:] = 0.0  # the nominal is already level: keep only the covariance
        self._sigma = euler_sigma(self._q, self.kf.P[PHI, PHI])
        self._tilt_sigma = math.sqrt(max(float(self.kf.P[0, 0] + self.kf.P[1, 1]), 0.0))

    def _learn_from_alignment(self, six: bool, per_block: int, q: FloatArray) -> None:
        """What the alignment second says about the IMU, used from then on (docs/estimator.md,
        "Parameters from the data"): one parameter set fits every IMU only if the sensor's own
        facts come from its data.

        - *Noise stays the model's.* The spread inside a block bounds the white noise from
          above, and a MEMS IMU is far quieter than this board's ADC steps (0.05 m/s² and
          0.1 °/s per sample against 0.29 m/s² and 0.3 °/s), but using it (in the gravity
          noise, the |f| test or the gyros' process noise) made every real trial worse
          (BROAD's undisturbed mean 1.05° → 1.46°): there the model's excess stands for what
          is not modelled (MEMS bias instability, vertical accelerations read as horizontal
          ones by the |f| test). So only the two facts below are learnt.
        - *Gravity as this IMU sees it.* An accelerometer scale error of 1 % makes ``|f|``
          read 0.1 m/s² above g at rest, which the disturbance test would take for a sustained
          acceleration for ever: the reference for ``|f| − g`` is the aligned mean ``|f|``
          when it is within 3 % of g and the alignment was quiet.
        - *Gyro bias prior.* The gyro mean minus the Earth rate is the bias plus any motion;
          where it exceeds the model's prior (a MEMS gyro's offset of 0.5 °/s against this
          board's 0.05 °/s) the prior is widened to it per axis (capped at 3 °/s), so that
          the rest and gravity updates can pull the bias there. A servo-held platform reads
          the Earth rate and widens nothing.
        """
        n = max(self._align_count, 1)
        k = max(per_block, 2)
        unbias = k / (k - 1.0)  # a block's spread is about its own mean
        f_sample = math.sqrt(self._al_f_var / n * unbias)
        f_norm = self._al_f_norm / n
        quiet = f_sample < 0.02 * self.gravity
        if quiet and abs(f_norm - self.gravity) < 0.03 * self.gravity:
            self._g_ref = f_norm
        earth_plat = quat.to_matrix1(q).T @ self.earth_rate_ref
        seen = np.abs(self._al_gyro / n - earth_plat)
        cap = math.radians(3.0)
        for i in range(3):
            var = min(float(seen[i]), cap) ** 2
            if var > self.kf.P[BIAS.start + i, BIAS.start + i]:
                self.kf.P[BIAS.start + i, BIAS.start + i] = var

    @property
    def drift_sigma(self) -> FloatArray:
        """1-σ ``(3,)`` rad/s of the drift estimate (constant, Gauss-Markov and g-sensitivity
        at the last specific force)."""
        j = _drift_jacobian(self._f_last - self._f_ref)
        cov = j @ self.kf.P[_DRIFT_STATES] @ j.T
        return np.sqrt(np.maximum(np.diag(cov), 0.0))

    def _corrected(self, f_mean: FloatArray) -> FloatArray:
        """The centre specific force ``(I + Ê)⁻¹ (f − â)`` of a block mean (platform)."""
        return self._acc_corr @ (f_mean - self._acc_bias)

    @property
    def acc_bias(self) -> FloatArray:
        """Estimated centre accelerometer bias ``(3,)`` m/s², platform frame."""
        return self._acc_bias.copy()

    def _drift_parts(self) -> tuple[FloatArray, FloatArray]:
        """Constant and Gauss-Markov drift, and the g-sensitivity, removed sample by sample as
        ``Ĝ (I + Ê)⁻¹ (f − â)``: vibration is removed where it happens, not one block late."""
        g_acc = self._gsens @ self._acc_corr  # Ĝ acting on the corrected specific force
        return self._bias + self._gm - g_acc @ self._acc_bias, g_acc

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        m = self.model
        dt = float(blocks.duration[b])
        n = max(int(blocks.count[b]), 1)
        six = bool(np.isfinite(blocks.pair_mean[b, 0]))
        r_mid = quat.to_matrix1(q_mid)
        f_plat = self._corrected(blocks.f_mean[b])
        # the drift this block's integration removed (its own mean specific force)
        removed = self._bias + self._gm + self._gsens @ f_plat
        w_mean = self._gain @ (blocks.gyro_mean[b] - removed)
        f_g = f_plat - self._f_ref  # what the G states multiply
        phi, qd = drift_dynamics(r_mid, self.earth_rate_ref, dt, m, self.rate_hz, w_mean, f_g)
        # filterpy's predict without its dense products; the error state is zero between steps
        # (fed back after every update), so Φ x stays zero
        self.kf.P = predict_covariance(self.kf.P, phi, qd)
        self._gm = self._gm * math.exp(-dt / m.gyro_gm_tau_s)
        self._f_last = f_plat
        drift_now = self._bias + self._gm + self._gsens @ f_plat
        self._t_elapsed += dt
        if self._t_elapsed <= self.align_s:
            self._align(blocks, b, q_mid, q_end, six)
            return
        p = self.kf.P

        z_rows: list[FloatArray] = []
        h_rows: list[FloatArray] = []
        r_diag: list[float] = []

        # 1. gravity direction from the (pair-averaged) specific force, bias removed, averaged
        # over a window of gravity_window_s: vibration averages out inside it, and the window
        # means, not the blocks, set the adaptive noise (docs/estimator.md, "Gravity")
        # (the block's mean in the axes of its mid sample, its own turn undone: f_mid)
        f_grav = self._corrected(blocks.f_mid[b])
        f_ref = r_mid @ f_grav
        self._g_sum += f_ref * n
        self._g_n += n
        self._g_dt += dt
        self._g_excess += abs(math.sqrt(float(f_grav @ f_grav)) - self._g_ref) * dt
        if self._g_dt >= self.gravity_window_s - 1e-9:
            self._gravity_update(r_mid, f_grav, six, z_rows, h_rows, r_diag, p)

        j = _drift_jacobian(f_g)  # ∂drift/∂(b, m, vec(G))
        kron_f = j[:, 6:15]  # ∂(G f)/∂vec(G) = kron(I, f_gᵀ)
        # 2. zero-rate update at rest: gyro = Rᵀ ω_ie + drift (eq. 6 with ω_pb = 0)
        quiet = self.use_zero_rate and rest_detected(blocks, b, self._g_ref, m, self.rate_hz)
        self._rest_window.push(quiet, blocks.f_mean[b], blocks.gyro_mean[b], dt)
        r_t = r_mid.T
        earth_plat = r_t @ self.earth_rate_ref
        cov_d = j @ p[_DRIFT_STATES] @ j.T
        cov_ref = r_mid @ cov_d @ r_mid.T
        # rest is only believed once gravity has pinned the horizontal drift: a servo-held
        # platform then shows gyro − Earth rate ≈ 0 ≠ drift and fails the window's rate test
        horizontal_known = max(cov_ref[0, 0], cov_ref[1, 1]) < self.rest_drift_sigma**2
        axes = np.zeros(3, dtype=bool)
        if quiet and horizontal_known:
            axes = self._rest_window.rest_axes(
                earth_plat + drift_now, np.sqrt(np.maximum(np.diag(cov_d), 0.0)),
                m, self.rate_hz, self.gravity, six, servo_rate=earth_plat,
            )
        self.rest = bool(np.any(axes))
        if self.rest:
            self.rest_blocks += 1
            hz = np.zeros((3, NX))
            hz[:, PHI] = r_t @ skew(self.earth_rate_ref)  # gyrocompassing term
            hz[:, BIAS] = _EYE3
            hz[:, GM] = _EYE3
            hz[:, G_SENS] = kron_f
            z_rest = blocks.gyro_mean[b] - (earth_plat + drift_now)
            z_rows.append(z_rest[axes])
            h_rows.append(hz[axes])
            r_diag += [m.arw(self.rate_hz) ** 2 / dt] * int(axes.sum())

        # 3. squared-rate consistency of the pair differences (eq. 2, corrected eq. 3):
        # s_i = Σ_{j≠i} ω_j² + p_i with the pair-term bias p_i calibrated whenever the rates
        # are known to be small, so that at high rate the squares speak for the gyro scale
        if self.use_squared_rate and six:
            a_mat = self._gain
            w_raw = blocks.gyro_mean[b] - drift_now
            w = a_mat @ w_raw
            var_raw = np.maximum(blocks.gyro_sq_mean[b] - blocks.gyro_mean[b] ** 2, 0.0)
            g_var = self._gyro_var
            # E[ω_j²] = (mean)² + within-block variance of the signal (noise variance removed)
            wsq = w**2 + np.maximum((a_mat**2) @ var_raw - g_var, 0.0)
            # leakage of the specific force's change into each pair difference
            f_leak = (f_plat - self._f_leak_ref)[None, :] / self._two_lever[:, None]
            leak = (self._pair_leak * f_leak).sum(axis=1)
            squares = wsq.sum() - wsq
            pred = squares + self._pair_bias + leak  # s_i = |ω|² − ω_i² + p_i + D_i·Δf/2L_i
            jac = _OFF_DIAGONAL_M2 * w[None, :]  # ∂s_i/∂drift_j (true rate = w − δdrift)
            hz = np.zeros((3, NX))
            hz[:, BIAS] = jac
            hz[:, GM] = jac
            hz[:, G_SENS] = jac @ kron_f
            # true rate ≈ (I − δM) w: ∂s_i/∂δM_jk = −2 w_j w_k for j ≠ i
            hz[:, GYRO_SCALE] = _kron_rows(jac, w)
            hz[:, PAIR_BIAS] = _EYE3
            # a pair term's scale error k_i: s_i = (1 + k_i) Σ_{j≠i} ω_j² + p_i
            hz[:, PAIR_SCALE] = np.diag(squares)
            for i in range(3):
                hz[i, PAIR_LEAK.start + 3 * i : PAIR_LEAK.start + 3 * i + 3] = f_leak[i]
            # the accelerometers' own scale errors (0.5 % each) scale s (the consider states
            # k) and turn a varying specific force into a pair difference (0.71 % of it): the
            # block mean's share is the states D above; the spread inside a block (vibration
            # of several g swamps the squares) is noise
            vib = math.sqrt(2.0) * 5e-3 * float(blocks.f_std[b]) / self._two_lever
            r_s = self._pair_term_var / n + vib**2
            innov = blocks.pair_mean[b] - pred
            s_cov = np.diag(hz @ p @ hz.T) + r_s
            d2 = innov**2 / s_cov
            # robust, like the gravity update: an outlier is de-weighted, never trusted
            r_s = np.where(d2 > 9.0, r_s * (d2 / 9.0) ** 2, r_s)
            z_rows.append(innov)
            h_rows.append(hz)
            r_diag += list(r_s)

        if not z_rows:  # between gravity windows: prediction only
            self._q = q_end
            self._drift = self._bias + self._gm + self._gsens @ f_plat
            self._sigma = euler_sigma(self._q, self.kf.P[PHI, PHI])
            self._tilt_sigma = math.sqrt(max(float(self.kf.P[0, 0] + self.kf.P[1, 1]), 0.0))
            return
        zz = np.concatenate(z_rows)
        hh = np.vstack(h_rows)
        # the accelerometer bias is learnt only while the platform turns fast enough to tell
        # it from a tilt error (bias_excitation_rate); otherwise it is a consider state
        w_turn = w_mean - earth_plat
        turning = math.sqrt(float(w_turn.dot(w_turn)))  # np.linalg.norm's formula
        consider = self._consider_always if turning > self._excitation_rate else self._consider_acc
        x, self.kf.P = schmidt_update(
            self.kf.x.reshape(-1), self.kf.P, zz, hh, np.diag(r_diag), consider)
        self._q = quat.multiply1(quat.exp_map1(x[PHI]), q_end)
        self._bias = self._bias + x[BIAS]
        self._gm = self._gm + x[GM]
        self._acc_bias = self._acc_bias + x[ACC_BIAS]
        self._acc_mat = self._acc_mat + x[ACC_SCALE].reshape(3, 3)
        self._acc_corr = np.asarray(np.linalg.inv(_EYE3 + self._acc_mat), dtype=np.float64)
        self._dm = self._dm + x[GYRO_SCALE].reshape(3, 3)
        self._gsens = self._gsens + x[G_SENS].reshape(3, 3)
        self._pair_bias = self._pair_bias + x[PAIR_BIAS]
        self._pair_leak = self._pair_leak + x[PAIR_LEAK].reshape(3, 3)
        self._gain = np.asarray(np.linalg.inv(_EYE3 + self._dm), dtype=np.float64)
        self.kf.x[:] = 0.0
        self._drift = self._bias + self._gm + self._gsens @ f_plat
        self._sigma = euler_sigma(self._q, self.kf.P[PHI, PHI])
        self._tilt_sigma = math.sqrt(max(float(self.kf.P[0, 0] + self.kf.P[1, 1]), 0.0))
