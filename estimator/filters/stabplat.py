"""The ``stabplat`` error-state Kalman filter (docs/estimator.md).

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .. import quaternion as quat
from .._filter_kernels import predict_covariance_jit, schmidt_update_jit
from ..core import Blocks, Estimator, euler_sigma
from ..errors import InputError
from ..tilt import levelling_rotation
from .kalman import (
    _kron_rows,
    _matrix_prior,
    inv3,
    skew,
)
from .measurements import gate_and_adapt, gravity_jacobian, gravity_measurement
from .process import (
    _drift_jacobian,
    bias_excitation_rate,
    process_noise_diagonal,
)
from .rest import RestWindow, rest_detected
from .sensor_model import SensorModel, sensor_leads
from .state import (
    _DRIFT_STATES,
    _EYE3,
    _OFF_DIAGONAL_M2,
    ACC_BIAS,
    ACC_SCALE,
    BIAS,
    G_SENS,
    GM,
    GYRO_SCALE,
    NX,
    PAIR_BIAS,
    PAIR_LEAK,
    PAIR_SCALE,
    PHI,
    TILT,
)

FloatArray = NDArray[np.float64]


# the entries of the squared-rate Jacobian that are fixed places (row i: its own pair term)
_ROW3 = np.arange(3)
_PAIR_BIAS_COLS = PAIR_BIAS.start + _ROW3
_PAIR_SCALE_COLS = PAIR_SCALE.start + _ROW3
_LEAK_ROWS = np.repeat(_ROW3, 3)
_LEAK_COLS = PAIR_LEAK.start + np.arange(9)

_NO_CONSIDER = np.zeros(NX, dtype=bool)

# one measurement: z (k,), H (k, NX) and the diagonal of R (k variances)
_Measurement = tuple[FloatArray, FloatArray, list[float]]


@dataclass(slots=True)
class _ErrorState:
    """The error state ``x (NX,)`` (zero between steps: fed back after every update) and its
    covariance ``P (NX, NX)``, by the names filterpy uses."""

    x: FloatArray
    P: FloatArray  # noqa: N815 (the Kalman literature's name)


@dataclass(frozen=True, slots=True)
class _Block:
    """What the prediction of one block leaves for its measurements: ``dt`` s, ``n`` samples,
    ``six`` accelerometers or a triad, ``r_mid`` (platform → ENU at mid-block), ``f_plat``
    the corrected mean specific force, ``w_mean`` the corrected mean rate, ``f_g`` what the
    G states multiply, ``drift_now`` the drift at ``f_plat``, ``j`` ∂drift/∂(b, m, vec(G)),
    ``earth_plat`` the Earth rate in platform axes."""

    dt: float
    n: int
    six: bool
    r_mid: FloatArray
    f_plat: FloatArray
    w_mean: FloatArray
    f_g: FloatArray
    drift_now: FloatArray
    j: FloatArray
    earth_plat: FloatArray


class StabplatEstimator(Estimator):
    """``stabplat``: the error-state Kalman filter of docs/estimator.md (its own Kalman algebra,
    :mod:`estimator.filters.kalman`; filterpy is not used here, docs/decisions.md).

    Parameters (all optional; one set for every rate and sensor): the :class:`SensorModel`
    fields, ``gravity_gate`` (innovation σ above which a gravity update is de-weighted),
    ``zero_rate`` (bool, rest updates), ``squared_rate`` (bool, pair-difference updates),
    ``initial_tilt_sigma_deg``, ``g_sensitivity_states`` (bool, G estimated instead of
    considered), ``pair_leak_states`` (bool, the leakage states D), ``lag_compensation``
    (bool, undo the sensors' output filters), ``bias_turn_window_s`` (the window whose net
    angle, with the block's own turn rate, must reach ``bias_excitation_rate`` for the
    accelerometer bias to be learnt; default twice the drift's correlation time, 0: the block's
    rate alone), ``bias_turn_gyro`` (bool, default off: that net angle from the gyros alone,
    not from the estimated attitude), ``bias_turn_mean_s`` (the turn rate averaged over that
    time instead; 0, the default: off), ``lp_residual_fraction`` and ``lp_rotation_error``
    (unset: the σ of the low-pass's residual from the motion; numbers put back the earlier
    constants),
    ``lp_sigma_memory`` (bool, default on: that σ follows the residual through the filter's
    own gain, so it outlasts the motion as the error does; off: only the current block's),
    ``lp_start_level`` (bool, default on: the low-pass starts from the alignment's level;
    off: from the first block after it, the rule before), and
    the tuning-free windows of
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
        # the gravity direction from the specific force low-passed in the (estimated) ENU
        # frame over this time constant, s (0: each block's own mean; docs/estimator.md)
        self.gravity_lowpass_s = float(params.pop("gravity_lowpass_s", 3.0))
        # what of the linear acceleration survives that low-pass, for the reported σ: this
        # fraction of the raw blocks' unexplained power, and the gyros' relative error
        # (scale, misalignment) times the angle turned over the time constant
        frac = params.pop("lp_residual_fraction", None)
        self.lp_residual_fraction = None if frac is None else float(frac)
        rot = params.pop("lp_rotation_error", None)
        self.lp_rotation_error = None if rot is None else float(rot)
        # how many time constants one low-passed direction counts for, as independent
        # measurements go (1: one per τ, which left the ship's gyro drift uncorrected for
        # too long: docs/estimator.md)
        self.lp_correlation = float(params.pop("lp_correlation", 0.3))
        # the σ of the residual the estimate follows is carried through the filter's own gain
        # per update (on) rather than set from the current block alone (off): the estimate
        # takes up a residual, and forgets it, at that gain, not when the motion stops
        self.lp_sigma_memory = bool(params.pop("lp_sigma_memory", True))
        # the low-pass starts from the alignment's level (on) or from the first block after
        # it (off, the rule before: docs/estimator.md)
        self.lp_start_level = bool(params.pop("lp_start_level", True))
        # g-sensitivity: estimated (True) or, by default, Schmidt consider states about the
        # specific force at the start, so σ carries the drift's change as the platform tilts
        # (docs/estimator.md)
        self.g_states = bool(params.pop("g_sensitivity_states", False))
        self.initial_tilt_sigma = math.radians(float(params.pop("initial_tilt_sigma_deg", 5.0)))
        self.leak_states = bool(params.pop("pair_leak_states", True))
        # the time over which the turn rate that releases the accelerometer bias is averaged,
        # s (0: each block's own rate; docs/estimator.md, "Error growth over 15 minutes")
        self.bias_turn_mean_s = float(params.pop("bias_turn_mean_s", 0.0))
        # the window over which the net angle turned must also reach bias_excitation_rate
        # (None: twice the Gauss-Markov drift's correlation time, the time of that rate's
        # argument, so that a roll period up to it turns by no net angle; 0: each block's own
        # turn rate alone, the rule before the net angle; docs/estimator.md)
        window = params.pop("bias_turn_window_s", None)
        # that net angle from the gyros alone (on) or, by default, from the estimated attitude,
        # which also counts the filter's heading corrections as turns (docs/estimator.md,
        # "Error growth over 15 minutes": on, the closed-loop ship was better on one seed of
        # three and worse on two, so it stays an option)
        self.bias_turn_gyro = bool(params.pop("bias_turn_gyro", False))
        self.bias_turn_window_s = (2.0 * self.model.gyro_gm_tau_s if window is None
                                   else float(window))
        # undo the sensors' first-order output filters (docs/estimator.md, "Sensor lag")
        if bool(params.pop("lag_compensation", True)):
            self._lead_gyro, self._lead_acc = sensor_leads(self.model, self.rate_hz)
        if params:
            raise InputError(f"stabplat: unknown parameter(s) {sorted(params)}")

    def _reset_filter(self) -> None:
        m = self.model
        self.kf = _ErrorState(np.zeros(NX), np.eye(NX))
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
        self._parts: tuple[FloatArray, FloatArray] | None = None  # _drift_parts, cached
        self._q_dt = math.nan  # the dt of the cached diagonal of Q
        self._q_diag = np.zeros(NX)
        # the estimates the error state corrects, in its layout (the attitude's slots unused:
        # the attitude is the quaternion), so that one addition injects them all; the
        # attributes below are views of it
        self._nominal = np.zeros(NX)
        nominal = self._nominal
        self._pair_bias = nominal[PAIR_BIAS]
        self._gsens = nominal[G_SENS].reshape(3, 3)
        self._f_last = np.array([0.0, 0.0, self.gravity])
        # consider mode: b is the drift at this specific force, G acts on the change from it
        self._f_ref = np.zeros(3) if self.g_states else np.array([0.0, 0.0, self.gravity])
        self._dm = nominal[GYRO_SCALE].reshape(3, 3)
        self._bias = nominal[BIAS]
        self._gm = nominal[GM]
        self._acc_bias = nominal[ACC_BIAS]
        # (I + E)⁻¹ of the estimated accelerometer scale/misalignment E: f = C (acc − a)
        self._acc_mat = nominal[ACC_SCALE].reshape(3, 3)
        self._acc_corr = np.eye(3)
        self._pair_leak = nominal[PAIR_LEAK].reshape(3, 3)
        self._f_leak_ref = np.array([0.0, 0.0, self.gravity])
        self.rest = False
        self.rest_blocks = 0
        self._innovation_var = 0.0
        self._g_sum = np.zeros(3)
        self._g_n = 0
        self._g_dt = 0.0
        self._g_excess = 0.0
        # the two stages of the gravity low-pass (ENU vectors, and the 2 × NX Jacobians)
        # (rows: the first and the second stage) of [f (3, ENU), vec(H) (2 NX), turn rate]
        self._lp: FloatArray | None = None
        self._raw_var = 0.0
        self._raw_dvar = 0.0  # the power of the raw direction's rate of change, rad²/s²
        self._zb_prev: FloatArray | None = None
        self._lp_innovation_var = 0.0
        self._lp_resid2 = 0.0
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
        self._turn_mean = np.zeros(3)  # rad/s, the turn rate low-passed over bias_turn_mean_s
        # the platform's rotation as its gyros measure it (each block's corrected rate,
        # Earth rate removed), without the filter's corrections: what turns R a against a
        # tilt error is the platform's rotation, not a re-estimate of its heading
        self._turn_q = quat.IDENTITY.copy()
        # those rotations at the blocks of the last bias_turn_window_s, a ring
        n_turn = max(int(math.ceil(self.bias_turn_window_s * self.filter_rate_hz)), 1) + 1
        self._turn_ring = np.zeros((n_turn, 3, 3))
        self._turn_t = np.full(n_turn, -math.inf)
        self._turn_i = 0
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
        self._report_sigma()

    def _gravity_update(
        self, hz: FloatArray, hph: FloatArray, six: bool
    ) -> _Measurement:
        """One gravity-direction measurement from the window's mean specific force (ENU);
        ``hz (2, NX)`` its Jacobian at the block, ``hph (2, 2)`` = ``hz P hzᵀ``."""
        m = self.model
        window = self._g_dt
        f_ref = self._g_sum / max(self._g_n, 1)
        fnorm = math.sqrt(float(f_ref @ f_ref))
        z = f_ref[:2] / fnorm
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
        sig2, self._innovation_var = gate_and_adapt(
            z, hph, sig2, noise2, self.gravity, self._innovation_var,
            min(window / self.adapt_s, 1.0), self.gravity_gate)
        self._g_sum = np.zeros(3)
        self._g_n = 0
        self._g_dt = 0.0
        self._g_excess = 0.0
        return z, hz, [sig2, sig2]

    def _lowpass_gravity_update(
        self,
        hz_block: FloatArray,
        hph_block: FloatArray,
        six: bool,
        p: FloatArray,
        turn_rate: float,
        f_ref: FloatArray,
        n_window: int,
        window: float,
    ) -> tuple[float, FloatArray, _Measurement]:
        """The gravity direction of the specific force low-passed in the estimated ENU frame,
        from the window's mean ``f_ref (3,)`` (ENU) of ``n_window`` samples over ``window`` s
        (``hz_block``, ``hph_block``: the block direction's Jacobian and ``H P Hᵀ``); returns
        the variance (rad², per horizontal axis) of what the estimate follows when it is used,
        its ``H P Hᵀ (2, 2)`` and the measurement.

        Two first-order stages of ``gravity_lowpass_s / 2`` each: the linear acceleration of a
        body whose velocity stays bounded averages out over seconds in an inertial frame (VQF's
        idea), while in the platform frame it does not. The low-pass state is carried in the
        estimated ENU frame, so it is rotated with every attitude correction (:meth:`_inject`):
        what it holds is then the past specific force brought to now through the gyros. Its
        residual (the low-passed linear acceleration) is correlated over the time constant,
        so each block's update counts for ``window / (lp_correlation · τ)`` of one
        independent measurement. A sustained acceleration (in the reference frame) survives
        the low-pass and shows as ``|f_lp|`` above g; the innovation power beyond what P
        explains sets a floor, and an outlier is de-weighted, as for the block measurement.
        """
        m = self.model
        tau = self.gravity_lowpass_s
        # the specific force, its Jacobian and the turn rate pass the same two stages at once
        now = np.concatenate((f_ref, hz_block.reshape(-1), (turn_rate,)))
        if self._lp is None:
            # start from the alignment's level (the attitude was levelled on the mean
            # specific force of the alignment second), not from this one block: in vibration
            # a single block is tens of degrees off, and the low-pass would hold that offset
            # for seconds while the filter follows it (vehicle: 0.6° → 4.4° in 4 s)
            start = now.copy()
            if self.lp_start_level:
                start[0:3] = (0.0, 0.0, self._g_ref)
                start[-1] = 0.0
            self._lp = np.vstack((start, start))
        a = 1.0 - math.exp(-2.0 * window / tau)
        lp = self._lp
        lp[0] += a * (now - lp[0])
        lp[1] += a * (lp[0] - lp[1])
        f_lp = self._lp[1, 0:3]
        hz = self._lp[1, 3 : 3 + 2 * NX].reshape(2, NX).copy()
        lp_turn = float(self._lp[1, -1])
        fnorm = math.sqrt(float(f_lp @ f_lp))
        z = f_lp[:2] / fnorm
        a_sample = m.acc_sigma(self.rate_hz) / (math.sqrt(2.0) if six else 1.0)
        # white noise through the two stages: about window / (2 τ) of one block's variance
        noise2 = a_sample**2 / max(n_window, 1) * min(window / tau, 1.0)
        # a sustained inertial acceleration survives the low-pass and lifts |f_lp| above g
        # (only above: a low-pass of vectors the gyros bring to now slightly misrotated is
        # shorter than g, which is no acceleration; read as one it locked gravity out)
        excess = max(fnorm - self._g_ref - 3.0 * math.sqrt(noise2), 0.0)
        sustained = 2.0 * self.gravity * excess
        # the raw block direction's unexplained power (τ = adapt_s): how hard the body moves
        fb = math.sqrt(float(f_ref @ f_ref))
        zb = f_ref[:2] / fb
        raw_power = 0.5 * float(zb @ zb) - 0.5 * float(hph_block[0, 0] + hph_block[1, 1])
        wr = min(window / self.adapt_s, 1.0)
        self._raw_var += wr * (min(max(raw_power, 0.0), 0.25) - self._raw_var)
        disturbance2 = max(m.acc_disturbance**2 + sustained,
                           self._lp_innovation_var * self.gravity**2)
        # ... and how fast it changes (the block-to-block derivative's power, its white
        # noise removed), which gives the motion's mean angular frequency (Rice's ω² =
        # E[ż²] / E[z²]); the two stages of τ/2 pass (1 + (ω τ/2)²)⁻² of its power
        noise_block = a_sample**2 / max(n_window, 1) / self.gravity**2
        if self._zb_prev is not None and window > 0.0:
            dz = (zb - self._zb_prev) / window
            d_power = 0.5 * float(dz @ dz) - 2.0 * noise_block / window**2
            self._raw_dvar += wr * (max(d_power, 0.0) - self._raw_dvar)
        self._zb_prev = zb
        if self.lp_residual_fraction is None:
            w2 = self._raw_dvar / max(self._raw_var, 1e-18)
            passed = self._raw_var / (1.0 + 0.25 * w2 * tau * tau) ** 2
        else:
            passed = self.lp_residual_fraction * self._raw_var
        if self.lp_rotation_error is None:
            # the gyros' relative error as the filter knows it: E|δM u|² for a random axis u
            # (the whole misrotation vector's, added to each horizontal axis: three times
            # what tilts a vertical vector, and what covers BROAD's slow rotations: see
            # docs/estimator.md, "Real recordings", before changing it)
            rel2 = float(np.trace(p[GYRO_SCALE, GYRO_SCALE])) / 3.0
        else:
            rel2 = self.lp_rotation_error**2
        resid2 = passed + rel2 * (lp_turn * tau) ** 2
        sig2 = (noise2 + disturbance2) / self.gravity**2
        hph = hz @ p @ hz.T
        sig2, self._lp_innovation_var = gate_and_adapt(
            z, hph, sig2, noise2, self.gravity, self._lp_innovation_var,
            min(window / self.adapt_s, 1.0), self.gravity_gate)
        # correlated over the low-pass: one update is worth window / (lp_correlation τ)
        sig2 *= max(self.lp_correlation * tau / window, 1.0)
        return resid2, hph, (z, hz, [sig2, sig2])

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
            # the nominal is already level: keep only the covariance (the same kernel as the
            # running updates, so that a warm-up through the alignment compiles it)
            _, self.kf.P = schmidt_update_jit(np.zeros(NX), self.kf.P, np.zeros(2), hz,
                                              np.full(2, max(var, 1e-12)), _NO_CONSIDER)
        self._report_sigma()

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

    def _report_sigma(self) -> None:
        """σ of (roll, pitch, azimuth) and of the tilt from P, plus the low-passed linear
        acceleration the estimate follows (``_lp_resid2`` rad² per horizontal axis): correlated
        over the low-pass's time constant, it is not averaged away by the updates, so it is an
        error of the estimate that P (which treats it as the measurement's noise) leaves out."""
        cov = self.kf.P[PHI, PHI].copy()
        cov[0, 0] += self._lp_resid2
        cov[1, 1] += self._lp_resid2
        self._sigma = euler_sigma(self._q, cov)
        self._tilt_sigma = math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0))

    @property
    def drift_sigma(self) -> FloatArray:
        """1-σ ``(3,)`` rad/s of the drift estimate (constant, Gauss-Markov and g-sensitivity
        at the last specific force)."""
        j = _drift_jacobian(self._f_last - self._f_ref)
        cov = j @ self.kf.P[_DRIFT_STATES] @ j.T
        return np.sqrt(np.maximum(np.diag(cov), 0.0))

    @property
    def gyro_scale_misalignment(self) -> FloatArray:
        """Estimated gyro scale and misalignment error δM ``(3, 3)``: measured rate =
        (I + δM) · rate + drift (docs/estimator.md; sent to the board as GYRO_CALIBRATION)."""
        return np.array(self._dm, dtype=np.float64)

    @property
    def gyro_scale_sigma(self) -> FloatArray:
        """1-σ ``(3, 3)`` of :attr:`gyro_scale_misalignment`, element by element."""
        var = np.diag(self.kf.P)[GYRO_SCALE]
        return np.sqrt(np.maximum(var, 0.0)).reshape(3, 3)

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
        if self._parts is None:  # computed once per filter step (the calls between reuse it)
            g_acc = self._gsens @ self._acc_corr  # Ĝ acting on the corrected specific force
            self._parts = (self._bias + self._gm - g_acc @ self._acc_bias, g_acc)
        return self._parts

    def _step(self, blocks: Blocks, b: int, q_mid: FloatArray, q_end: FloatArray) -> None:
        """predict → measurements → update → inject (docs/estimator.md)."""
        self._parts = None  # the drift's parts change with the step
        blk = self._predict(blocks, b, q_mid)
        self._t_elapsed += blk.dt
        if self.bias_turn_gyro:
            turn = quat.exp_map1((blk.w_mean - blk.earth_plat) * blk.dt)
            self._turn_q = quat.normalize(quat.multiply1(self._turn_q, turn))
        if self._t_elapsed <= self.align_s:
            self._align(blocks, b, q_mid, q_end, blk.six)
            return
        found = (self._gravity_direction(blocks, b, blk), self._zero_rate(blocks, b, blk),
                 self._squared_rates(blocks, b, blk))
        measurements = [mz for mz in found if mz is not None]
        if not measurements:  # between gravity windows: prediction only
            self._q = q_end
            self._drift = self._bias + self._gm + self._gsens @ blk.f_plat
            self._report_sigma()
            return
        x = self._update(measurements, blk)
        self._inject(x, q_end, blk.f_plat)

    def _predict(self, blocks: Blocks, b: int, q_mid: FloatArray) -> _Block:
        """``P ← Φ P Φᵀ + Q`` over block ``b`` (eq. 6) and the block's quantities that every
        measurement uses."""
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
        if dt != self._q_dt:  # Q depends on dt alone (constant at a steady sample rate)
            self._q_dt, self._q_diag = dt, process_noise_diagonal(dt, m, self.rate_hz)
        # the covariance predict using Φ's structure (drift_dynamics, jitted); the error
        # state is zero between steps (fed back after every update), so Φ x stays zero
        self.kf.P = predict_covariance_jit(
            self.kf.P, r_mid, self.earth_rate_ref, dt, w_mean, f_g, m.gyro_gm_tau_s,
            self._q_diag)
        self._gm *= math.exp(-dt / m.gyro_gm_tau_s)
        self._f_last = f_plat
        drift_now = self._bias + self._gm + self._gsens @ f_plat
        j = _drift_jacobian(f_g)  # ∂drift/∂(b, m, vec(G))
        earth_plat = r_mid.T @ self.earth_rate_ref
        return _Block(dt, n, six, r_mid, f_plat, w_mean, f_g, drift_now, j, earth_plat)

    def _gravity_direction(self, blocks: Blocks, b: int, blk: _Block) -> _Measurement | None:
        """The gravity direction (eq. 1 in error form), once per gravity window."""
        n, dt, six, r_mid = blk.n, blk.dt, blk.six, blk.r_mid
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
            hz = gravity_jacobian(r_mid, f_grav, self.gravity)
            hph = hz @ self.kf.P @ hz.T
            if self.gravity_lowpass_s <= 0.0:
                return self._gravity_update(hz, hph, six)
            # both directions, the block's own and the low-passed one; the one whose noise
            # is smaller is used (a quiet platform: the block's; a moving body: the low-pass)
            window = (self._g_sum / max(self._g_n, 1), self._g_n, self._g_dt)
            block = self._gravity_update(hz, hph, six)
            w_turn = blk.w_mean - blk.earth_plat
            resid2, hph_low, low = self._lowpass_gravity_update(
                hz, hph, six, self.kf.P, math.sqrt(float(w_turn @ w_turn)), *window)
            use_low = low[2][0] < block[2][0]
            if use_low:
                self._follow_residual(resid2, hph_low, low[2][0])
                return low
            self._follow_residual(0.0, hph, block[2][0])
            return block
        return None

    def _follow_residual(self, resid2: float, hph: FloatArray, sig2: float) -> None:
        """The variance (rad² per horizontal axis) of the error the estimate has taken up from
        the low-pass's residual, ``_lp_resid2``, given this update's residual ``resid2`` (0
        when the block's own direction is used), its ``H P Hᵀ (2, 2)`` and noise ``sig2`` (rad² per
        axis).

        An update moves the estimate by the fraction ``κ = H P Hᵀ / (H P Hᵀ + σ²)`` (per axis,
        P before the update) of its innovation, so an error taken up from a slowly varying
        residual b follows ``e ← e + κ (b − e)``: its variance is carried the same way. With
        the low-pass's σ² inflated for its correlation, κ is small (0.005-0.009 per 50 ms
        block on BROAD: 5-10 s), and the error left by a fast rotation outlasts the
        rotation by as long, as the recordings' errors after each motion do (docs/estimator.md).
        """
        if not self.lp_sigma_memory:
            self._lp_resid2 = resid2
            return
        hph_axis = 0.5 * float(hph[0, 0] + hph[1, 1])
        kappa = hph_axis / (hph_axis + sig2)
        self._lp_resid2 += kappa * (resid2 - self._lp_resid2)

    def _zero_rate(self, blocks: Blocks, b: int, blk: _Block) -> _Measurement | None:
        """Zero-rate update at rest (rest detection: :mod:`estimator.filters.rest`)."""
        m, dt, six, r_mid, p = self.model, blk.dt, blk.six, blk.r_mid, self.kf.P
        drift_now, earth_plat, j = blk.drift_now, blk.earth_plat, blk.j
        kron_f = j[:, 6:15]  # ∂(G f)/∂vec(G) = kron(I, f_gᵀ)
        # 2. zero-rate update at rest: gyro = Rᵀ ω_ie + drift (eq. 6 with ω_pb = 0)
        quiet = self.use_zero_rate and rest_detected(blocks, b, self._g_ref, m, self.rate_hz)
        self._rest_window.push(quiet, blocks.f_mean[b], blocks.gyro_mean[b], dt)
        self.rest = False
        if not quiet:
            return None
        cov_d = j @ p[_DRIFT_STATES] @ j.T
        cov_ref = r_mid @ cov_d @ r_mid.T
        # rest is only believed once gravity has pinned the horizontal drift: a servo-held
        # platform then shows gyro − Earth rate ≈ 0 ≠ drift and fails the window's rate test
        if not max(cov_ref[0, 0], cov_ref[1, 1]) < self.rest_drift_sigma**2:
            return None
        axes = self._rest_window.rest_axes(
            earth_plat + drift_now, np.sqrt(np.maximum(np.diag(cov_d), 0.0)),
            m, self.rate_hz, self.gravity, six, servo_rate=earth_plat,
        )
        self.rest = bool(np.any(axes))
        if self.rest:
            self.rest_blocks += 1
            hz = np.zeros((3, NX))
            hz[:, PHI] = r_mid.T @ skew(self.earth_rate_ref)  # gyrocompassing term
            hz[:, BIAS] = _EYE3
            hz[:, GM] = _EYE3
            hz[:, G_SENS] = kron_f
            z_rest = blocks.gyro_mean[b] - (earth_plat + drift_now)
            return z_rest[axes], hz[axes], [m.arw(self.rate_hz) ** 2 / dt] * int(axes.sum())
        return None

    def _squared_rates(self, blocks: Blocks, b: int, blk: _Block) -> _Measurement | None:
        """Squared-rate consistency of the pair differences (six accelerometers only)."""
        n, six, f_plat, drift_now, p = blk.n, blk.six, blk.f_plat, blk.drift_now, self.kf.P
        kron_f = blk.j[:, 6:15]  # ∂(G f)/∂vec(G) = kron(I, f_gᵀ)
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
            hz[_ROW3, _PAIR_BIAS_COLS] = 1.0
            # a pair term's scale error k_i: s_i = (1 + k_i) Σ_{j≠i} ω_j² + p_i
            hz[_ROW3, _PAIR_SCALE_COLS] = squares
            # pair difference i leaks D_i · Δf / 2L_i: row i of vec(D)
            hz[_LEAK_ROWS, _LEAK_COLS] = f_leak.reshape(-1)
            # the accelerometers' own scale errors (0.5 % each) scale s (the consider states
            # k) and turn a varying specific force into a pair difference (0.71 % of it): the
            # block mean's share is the states D above; the spread inside a block (vibration
            # of several g swamps the squares) is noise
            vib = math.sqrt(2.0) * 5e-3 * float(blocks.f_std[b]) / self._two_lever
            r_s = self._pair_term_var / n + vib**2
            innov = blocks.pair_mean[b] - pred
            s_cov = ((hz @ p) * hz).sum(axis=1) + r_s  # diag(H P Hᵀ) + R
            d2 = innov**2 / s_cov
            # robust, like the gravity update: an outlier is de-weighted, never trusted
            r_s = np.where(d2 > 9.0, r_s * (d2 / 9.0) ** 2, r_s)
            return innov, hz, list(r_s)
        return None

    def _update(self, measurements: list[_Measurement], blk: _Block) -> FloatArray:
        """The Joseph-form update with this block's consider states; returns the error state."""
        zz = np.concatenate([mz[0] for mz in measurements])
        hh = np.vstack([mz[1] for mz in measurements])
        r_diag = [r for mz in measurements for r in mz[2]]
        # the accelerometer bias is learnt only while the platform turns fast enough to tell
        # it from a tilt error (bias_excitation_rate); otherwise it is a consider state
        # with bias_turn_mean_s > 0, the rotation rate's mean over that time, not the block's:
        # an oscillation (a ship's roll) turns the bias by no net angle, and its lever-arm
        # accelerations, in phase with it, are learnt as bias (docs/estimator.md)
        w_turn = blk.w_mean - blk.earth_plat
        if self.bias_turn_mean_s > 0.0:
            a = min(blk.dt / self.bias_turn_mean_s, 1.0)
            self._turn_mean += a * (w_turn - self._turn_mean)
            w_turn = self._turn_mean
        turning = math.sqrt(float(w_turn.dot(w_turn)))  # np.linalg.norm's formula
        if self.bias_turn_mean_s <= 0.0 and self.bias_turn_window_s > 0.0:
            turning = min(turning, self._net_turn_rate(
                quat.to_matrix1(self._turn_q) if self.bias_turn_gyro else blk.r_mid))
        consider = self._consider_always if turning > self._excitation_rate else self._consider_acc
        x, self.kf.P = schmidt_update_jit(
            self.kf.x, self.kf.P, zz, hh, np.array(r_diag), consider)
        return x

    def _net_turn_rate(self, r_mid: FloatArray) -> float:
        """The net angle the platform has turned over the last ``bias_turn_window_s`` (the
        angle of ``R_now R_thenᵀ``, ``r_mid`` the platform's rotation now: the estimated
        attitude, or with ``bias_turn_gyro`` as the gyros alone measure it) over the window,
        rad/s (while it fills, the angle since the first block over the whole window).

        ``bias_excitation_rate`` compares how far ``R a`` moves over a correlation time
        with how far the drift moves the tilt in it: what moves ``R a`` is the net rotation
        over that time, not the rate. A rocking platform turns by no net angle over its
        periods, while its mount's lever-arm accelerations, in phase with the rocking, look
        like a bias (docs/estimator.md, "Error growth over 15 minutes")."""
        i = self._turn_i
        n = len(self._turn_t)
        self._turn_ring[i] = r_mid
        self._turn_t[i] = self._t_elapsed
        self._turn_i = (i + 1) % n
        j = self._turn_i  # the oldest entry
        if not math.isfinite(float(self._turn_t[j])):  # not yet a window: the first block's
            j = 0
        span = self._t_elapsed - float(self._turn_t[j])
        cos_angle = 0.5 * (float((r_mid * self._turn_ring[j]).sum()) - 1.0)
        # over the whole window even while it fills: a net angle of rate × window is needed
        return math.acos(min(max(cos_angle, -1.0), 1.0)) / max(span, self.bias_turn_window_s)

    def _inject(self, x: FloatArray, q_end: FloatArray, f_plat: FloatArray) -> None:
        """The error state into the nominal one, then reset to zero."""
        correction = quat.exp_map1(x[PHI])
        self._q = quat.multiply1(correction, q_end)
        if self._lp is not None:  # the low-pass state is held in the estimated ENU frame
            turn = quat.to_matrix1(correction)
            self._lp[:, 0:3] = self._lp[:, 0:3] @ turn.T
        # b, m, a, δM, G, p, E, D (and k, a consider state: its x is zero) through their views
        self._nominal[BIAS.start :] += x[BIAS.start :]
        self._acc_corr = inv3(_EYE3 + self._acc_mat)
        self._gain = inv3(_EYE3 + self._dm)
        self.kf.x[:] = 0.0
        self._drift = self._bias + self._gm + self._gsens @ f_plat
        self._report_sigma()
