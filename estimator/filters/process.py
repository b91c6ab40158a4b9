"""The error dynamics (eq. 6 in vector form) and the drift's Jacobian and excitation rate.

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .kalman import skew
from .sensor_model import SensorModel
from .state import (
    _EYE3,
    BIAS,
    G_SENS,
    GM,
    GYRO_SCALE,
    NX,
    PHI,
)

FloatArray = NDArray[np.float64]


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
    # F is zero outside rows 0:3 (φ) and the diagonal of rows 6:9 (m), so are F Δt and its
    # square; Φ = I + F Δt + ½ (F Δt)² is the identity plus those blocks (transition_rows)
    zero = np.zeros(3)
    top, gm_diag = transition_rows(
        r_plat_to_ref, earth_rate_ref, duration, model,
        zero if rate is None else rate, zero if specific_force is None else specific_force)
    phi = np.eye(NX)
    phi[PHI, 0:30] += top
    phi[6, 6] = phi[7, 7] = phi[8, 8] = gm_diag
    q = np.diag(process_noise_diagonal(duration, model, rate_hz))
    return phi, q


def transition_rows(
    r_plat_to_ref: FloatArray,
    earth_rate_ref: FloatArray,
    duration: float,
    model: SensorModel,
    rate: FloatArray,
    specific_force: FloatArray,
) -> tuple[FloatArray, float]:
    """What :func:`drift_dynamics`' ``Φ`` holds beyond the identity, for
    :func:`~estimator.filters.kalman.predict_covariance_rows`: ``top (3, 30)`` with
    ``Φ[0:3, 0:30] = I + top`` (F Δt + ½ (F Δt)² of the φ rows; the columns after G are zero)
    and the diagonal of ``Φ[6:9, 6:9]``. The same terms as ``drift_dynamics``."""
    dt = float(duration)
    r = r_plat_to_ref
    top = np.zeros((3, 30))
    top[:, PHI] = skew(earth_rate_ref) * -dt
    top[:, BIAS] = r * -dt
    top[:, GM] = top[:, BIAS]
    top[:, GYRO_SCALE] = (r[:, :, None] * (rate * -dt)[None, None, :]).reshape(3, 9)
    top[:, G_SENS] = (r[:, :, None] * (specific_force * -dt)[None, None, :]).reshape(3, 9)
    gm = (-1.0 / model.gyro_gm_tau_s) * dt
    top_sq = top[:, PHI] @ top
    top_sq[:, GM] += top[:, GM] * gm
    top += 0.5 * top_sq
    return top, (1.0 + gm) + 0.5 * (gm * gm)


def process_noise_diagonal(duration: float, model: SensorModel, rate_hz: float) -> FloatArray:
    """The diagonal ``(NX,)`` of :func:`drift_dynamics`' (diagonal) ``Q``."""
    dt = float(duration)
    q_b = model.gyro_bias_walk**2 * dt
    q_m = model.gyro_gm_sigma**2 * (1.0 - math.exp(-2.0 * dt / model.gyro_gm_tau_s))
    q_phi = model.arw(rate_hz) ** 2 * dt + (q_b + q_m) * dt * dt / 3.0
    q_a = (1e-5**2) * dt
    q_p = model.pair_bias_walk**2 * dt
    return np.array([q_phi] * 3 + [q_b] * 3 + [q_m] * 3 + [q_a] * 3 + [0.0] * 18 + [q_p] * 3
                    + [0.0] * 21)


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
