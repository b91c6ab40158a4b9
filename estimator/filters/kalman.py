"""The Kalman algebra: skew matrices, Kronecker Jacobians, the structured predict and the
Joseph-form update with Schmidt consider states.

Part of :mod:`estimator.filters`; see its docstring."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .state import (
    DYNAMIC,
)

FloatArray = NDArray[np.float64]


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

def inv3(m: FloatArray) -> FloatArray:
    """``m⁻¹`` of a 3 × 3 matrix in closed form (the adjugate over the determinant): the same
    matrix as ``np.linalg.inv`` to rounding, without its per-call overhead."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    if det == 0.0:
        raise np.linalg.LinAlgError("singular 3 x 3 matrix")
    r = 1.0 / det
    return np.array([
        [c00 * r, (c * h - b * i) * r, (b * f - c * e) * r],
        [c01 * r, (a * i - c * g) * r, (c * d - a * f) * r],
        [c02 * r, (b * g - a * h) * r, (a * e - b * d) * r],
    ])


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
    # equal for any K, in products of n × k instead of n × n; PHᵀ Kᵀ is (K (PHᵀ)ᵀ)ᵀ, and the
    # symmetric part ½ (P⁺ + P⁺ᵀ) is taken in place (no n × n temporaries beyond two)
    kph = k @ ph.T
    p_new = (k @ s) @ k.T
    p_new -= kph
    p_new -= kph.T
    p_new += p
    p_new += p_new.T
    p_new *= 0.5
    return x_new, p_new
