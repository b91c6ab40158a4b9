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
