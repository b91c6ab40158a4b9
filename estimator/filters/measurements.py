"""Measurement models of the stabplat filter (the gravity direction, eq. 1 in error form).

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .. import quaternion as quat
from .kalman import _kron_rows
from .state import (
    ACC_BIAS,
    ACC_SCALE,
    NX,
)

FloatArray = NDArray[np.float64]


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


def gate_and_adapt(
    z: FloatArray,
    hph: FloatArray,
    sig2: float,
    noise2: float,
    gravity: float,
    innovation_var: float,
    weight: float,
    gate: float,
) -> tuple[float, float]:
    """The robust part of a gravity-direction update: ``(σ² de-weighted, innovation variance)``.

    ``z (2,)`` the innovation, ``hph (2, 2)`` its ``H P Hᵀ``, ``sig2`` (rad²) the noise of each
    component, ``noise2`` (m²/s⁴) its white-noise share. The Mahalanobis distance
    ``d² = zᵀ S⁻¹ z`` with ``S = H P Hᵀ + σ² I`` de-weights an outlier (``d > gate``: σ²
    scaled by ``(d² / gate²)²``, never trusted), and the adaptive noise is a running mean
    (``weight`` = window / adapt_s, at most 1) of the innovation power beyond what P and the
    white noise explain, each window's share clipped to ``25 σ²`` so one outlier cannot rule
    it. The block direction and the low-passed one both use it (docs/estimator.md, "Gravity").
    """
    (h00, h01), (_, h11) = hph.tolist()
    s00, s01, s11 = h00 + sig2, h01, h11 + sig2
    z0, z1 = float(z[0]), float(z[1])
    d2 = (s11 * z0 * z0 - 2.0 * s01 * z0 * z1 + s00 * z1 * z1) / (s00 * s11 - s01 * s01)
    excess_power = 0.5 * (z0 * z0 + z1 * z1) - 0.5 * (h00 + h11) - noise2 / gravity**2
    cap = 25.0 * max(sig2, 1e-12)
    innovation_var += weight * (min(max(excess_power, 0.0), cap) - innovation_var)
    if d2 > gate**2:
        sig2 *= (d2 / gate**2) ** 2
    return sig2, innovation_var
